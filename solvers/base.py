"""The solver protocol: :class:`Solver`, :class:`SolveResult`, :class:`Status`, the registry.

A solver is a class with explicit keyword hyper-parameters (no logic in ``__init__``) that
implements :meth:`Solver._solve` on a :class:`factors.CompiledGraph`. :meth:`Solver.solve`
wraps it: compiles the graph, validates ``init``, times the run, records the trace, recomputes
the energy from the graph and builds the frozen :class:`SolveResult`.

Register with the decorator::

    @register
    class MySolver(Solver):
        name = "mine"
        exact = False
        def __init__(self, *, iterations: int = 10, seed: int | None = 0):
            self.iterations = iterations
            self.seed = seed
        def _solve(self, graph, init, run):
            labels = ...
            run.report(labels)          # trace point; returns True when asked to stop
            return Outcome(labels, status=Status.FEASIBLE)

The contract :meth:`Solver.solve` enforces for every solver (so no solver can break it):

- ``status`` is OR-Tools' vocabulary (:class:`Status`); why the run stopped is apart from it
  (:class:`StopReason`).
- ``time_limit`` (seconds, finite and > 0, or None) bounds the wall time of ``solve()`` from
  entry to return: parameter checks, compilation, the feasibility check, model building and
  search. Solvers poll :meth:`Run.check_time` in long loops; when it fires, the best labeling
  reported so far is returned.
- Before any solver runs, the shared feasibility check (:func:`solvers.feasibility.check`)
  decides whether the hard constraints alone can be met; if they cannot, every solver
  returns ``INFEASIBLE`` (bound ``inf``).
- A finite energy is ``FEASIBLE`` (or ``OPTIMAL``); an infinite one is ``UNKNOWN`` (or
  ``INFEASIBLE`` when proven). ``OPTIMAL`` needs a bound within :func:`optimality_tolerance`
  of the energy; a claim that fails is downgraded to ``FEASIBLE`` and said so in
  ``info["contract"]``.
"""

from __future__ import annotations

import enum
import inspect
import math
import numbers
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from factors import CompiledGraph, FactorGraph

__all__ = [
    "OPTIMALITY_ABS_TOL",
    "OPTIMALITY_REL_TOL",
    "Outcome",
    "Run",
    "SolveResult",
    "Solver",
    "SolverUnavailable",
    "Status",
    "StopReason",
    "TimeLimitReached",
    "TracePoint",
    "UnsupportedGraph",
    "available",
    "get",
    "optimality_tolerance",
    "register",
    "registered",
    "solve",
]


class Status(str, enum.Enum):
    """What is known about the result, in OR-Tools' vocabulary (why the run stopped is
    :class:`StopReason`, apart from it)."""

    OPTIMAL = "OPTIMAL"  # proven: bound within optimality_tolerance of the energy
    FEASIBLE = "FEASIBLE"  # a labeling of finite energy, optimality not proven
    INFEASIBLE = "INFEASIBLE"  # proven: no labeling satisfies the hard constraints
    UNKNOWN = "UNKNOWN"  # nothing feasible found, nothing proven
    MODEL_INVALID = "MODEL_INVALID"  # the model itself is malformed (kept for OR-Tools parity)

    def __str__(self) -> str:
        return self.value


class StopReason(str, enum.Enum):
    """Why a run stopped."""

    COMPLETED = "completed"  # the method ran to its end (proof, exhaustion, its own rule)
    TIME_LIMIT = "time_limit"
    ITERATION_LIMIT = "iteration_limit"
    CONVERGED = "converged"  # an iterative method reached its fixed point / tolerance
    CALLBACK = "callback"  # the callback asked to stop

    def __str__(self) -> str:
        return self.value


#: ``OPTIMAL`` means ``energy - bound <= optimality_tolerance(energy, q)``: this absolute part,
#: plus this relative part times ``|energy|``, plus twice the quantisation error ``q`` the
#: solver reports in ``info["quantization_error"]`` (integer back-ends prove the optimum of the
#: rounded energy; the true optimum is then within ``2 q``).
OPTIMALITY_ABS_TOL = 1e-6
OPTIMALITY_REL_TOL = 1e-9


def optimality_tolerance(energy: float, quantization_error: float = 0.0) -> float:
    """The one tolerance of an ``OPTIMAL`` claim: ``energy - bound`` may not exceed it."""
    e = abs(float(energy)) if np.isfinite(energy) else 0.0
    return OPTIMALITY_ABS_TOL + OPTIMALITY_REL_TOL * e + 2.0 * float(quantization_error)


class TimeLimitReached(Exception):
    """Raised by :meth:`Run.check_time` inside a solver; :meth:`Solver.solve` catches it and
    returns the best labeling reported so far (never seen by callers)."""


class SolverUnavailable(RuntimeError):
    """The solver's optional back-end is not installed."""


class UnsupportedGraph(ValueError):
    """The solver cannot handle this graph (e.g. higher-order factors for a pairwise solver)."""


@dataclass(frozen=True)
class TracePoint:
    """One point of the anytime trace: seconds since start, best energy, best bound."""

    time: float
    energy: float
    bound: float | None


@dataclass(frozen=True)
class SolveResult:
    """The one result type of every solver.

    Attributes
    ----------
    labels : int64 [n], read-only
        Complete, in-range labeling.
    energy : float
        Recomputed by the graph (``inf`` if the labeling breaks a hard constraint).
    bound : float or None
        A proven lower bound on the optimum, or None. ``inf`` when infeasibility is proven.
    status : Status
    wall_time : float
        Seconds from entry to return of ``solve()`` (parameter checks, compilation,
        feasibility check, model building and search).
    solver : str
        Registry name.
    seed : int or None
    params : mapping
        The hyper-parameters used (``get_params()``).
    trace : tuple of TracePoint
    persistent : bool [n] or None
        Labels proven to belong to some optimal labeling (QPBO persistency), or None.
    info : mapping
        Solver-specific extras (quantisation error, back-end status, penalty used, ...);
        ``info["contract"]`` lists what :meth:`Solver.solve` corrected, if anything.
    stop_reason : StopReason
        Why the run stopped.
    """

    labels: np.ndarray
    energy: float
    bound: float | None
    status: Status
    wall_time: float
    solver: str
    seed: int | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    trace: tuple = ()
    persistent: np.ndarray | None = None
    info: Mapping[str, Any] = field(default_factory=dict)
    stop_reason: StopReason = StopReason.COMPLETED

    @property
    def gap(self) -> float | None:
        """``energy - bound`` (None without a bound)."""
        if self.bound is None:
            return None
        if np.isinf(self.energy) and np.isinf(self.bound):
            return 0.0
        return float(self.energy - self.bound)

    @property
    def proven_optimal(self) -> bool:
        return self.status == Status.OPTIMAL

    def to_dict(self) -> dict:
        """JSON-friendly dict (keys energy, status, stop_reason, bound, wall_time, labels, ...)."""

        def num(x):
            if x is None:
                return None
            x = float(x)
            return x if np.isfinite(x) else ("inf" if x > 0 else "-inf")

        return {
            "energy": num(self.energy),
            "status": self.status.value,
            "stop_reason": self.stop_reason.value,
            "bound": num(self.bound),
            "wall_time": float(self.wall_time),
            "labels": [int(v) for v in self.labels],
            "solver": self.solver,
            "seed": self.seed,
            "params": {k: _jsonable(v) for k, v in self.params.items()},
        }


def _jsonable(v):
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    if isinstance(v, np.generic):
        return v.item()
    return repr(v)


@dataclass(frozen=True)
class Outcome:
    """What :meth:`Solver._solve` returns; :meth:`Solver.solve` turns it into a SolveResult.

    ``energy`` is not part of it on purpose: the wrapper recomputes it from the graph.
    ``stop_reason`` None lets the wrapper infer it (callback, time limit, else completed).
    """

    labels: np.ndarray
    status: Status
    bound: float | None = None
    persistent: np.ndarray | None = None
    info: Mapping[str, Any] = field(default_factory=dict)
    stop_reason: StopReason | None = None


class Run:
    """Per-call context handed to :meth:`Solver._solve`: clock, trace, callback, time limit."""

    def __init__(
        self,
        graph: CompiledGraph,
        callback: Callable[[TracePoint], bool | None] | None,
        time_limit: float | None,
        start: float | None = None,
    ) -> None:
        self.graph = graph
        self.callback = callback
        self.time_limit = time_limit
        self.start = time.perf_counter() if start is None else start
        self.trace: list[TracePoint] = []
        self.best_energy = np.inf
        self.best_bound: float | None = None
        self.best_labels: np.ndarray | None = None
        self.stopped = False

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def time_left(self) -> float | None:
        """Seconds left of the time limit (None without one)."""
        if self.time_limit is None:
            return None
        return max(0.0, self.time_limit - self.elapsed())

    def out_of_time(self) -> bool:
        left = self.time_left()
        return left is not None and left <= 0.0

    def check_time(self) -> None:
        """Raise :class:`TimeLimitReached` when the time limit has passed (poll it in long
        loops: model building, sweeps); :meth:`Solver.solve` then returns the best labeling
        reported so far."""
        if self.time_limit is not None and self.elapsed() >= self.time_limit:
            raise TimeLimitReached

    def report(
        self, labels=None, *, energy: float | None = None, bound: float | None = None
    ) -> bool:
        """Record a trace point (a new labeling and/or bound).

        Pass ``labels`` (energy is then computed by the graph) or an ``energy`` already
        computed from the graph. Returns True when the callback asked to stop; afterwards
        :attr:`stopped` is True and the solver should return its best labeling (the wrapper
        sets ``stop_reason`` to ``callback``).
        """
        if labels is not None:
            energy = float(self.graph.energy(labels))
            if energy < self.best_energy or self.best_labels is None:
                self.best_labels = np.array(labels, dtype=np.int64).reshape(-1)
        if energy is not None and energy < self.best_energy:
            self.best_energy = float(energy)
        if bound is not None and (self.best_bound is None or bound > self.best_bound):
            self.best_bound = float(bound)
        pt = TracePoint(self.elapsed(), float(self.best_energy), self.best_bound)
        self.trace.append(pt)
        if self.callback is not None and self.callback(pt):
            self.stopped = True
        return self.stopped


class Solver:
    """Base class of every solver.

    Subclasses set the class attributes, define ``__init__`` with keyword-only
    hyper-parameters stored under the same names (scikit-learn's rule), and implement
    :meth:`_solve`.

    Class attributes
    ----------------
    name : str
        Registry name.
    exact : bool
        Returns ``OPTIMAL`` with the optimum when run to completion (the conformance suite
        holds it to that).
    max_arity : int or None
        Largest soft-factor arity handled (None: any).
    binary_only : bool
        Only graphs whose variables have <= 2 states.
    max_variables : int or None
        Refuses larger graphs (brute force).
    """

    name: ClassVar[str] = ""
    exact: ClassVar[bool] = False
    max_arity: ClassVar[int | None] = None
    binary_only: ClassVar[bool] = False
    max_variables: ClassVar[int | None] = None

    def __init__(self) -> None:  # subclasses define their own keyword-only parameters
        pass

    # ---- scikit-learn style parameters ---------------------------------------------------
    @classmethod
    def param_names(cls) -> list[str]:
        """The constructor's keyword hyper-parameters, in signature order."""
        sig = inspect.signature(cls.__init__)
        return [
            p.name
            for p in sig.parameters.values()
            if p.name != "self" and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]

    _param_names = param_names  # the old private name, kept for callers that use it

    def validate_params(self) -> None:
        """Raise ``ValueError`` naming the parameter and value when one is out of range.

        One rule from the signature's defaults: ``time_limit``, ``*_time_limit`` and
        ``*deterministic_time`` are None or finite > 0 (seconds); a parameter whose default is a bool takes a bool; an int
        default takes an integer >= 0 (``seed``: any integer); a float default takes a finite
        number >= 0; a number given where the default is None must be finite. Subclasses
        extend it for tighter ranges.
        """
        sig = inspect.signature(type(self).__init__)
        for k in self.param_names():
            v = getattr(self, k)
            d = sig.parameters[k].default
            where = f"solver {self.name!r}: parameter {k}"
            if k == "time_limit" or k.endswith(("_time_limit", "deterministic_time")):
                if v is None and (k == "time_limit" or d is None):
                    continue
                if (
                    isinstance(v, bool)
                    or not isinstance(v, numbers.Real)
                    or not math.isfinite(float(v))
                    or float(v) <= 0
                ):
                    raise ValueError(f"{where} must be a finite number of seconds > 0, got {v!r}")
                continue
            if isinstance(d, bool):
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"{where} must be True or False, got {v!r}")
            elif isinstance(d, numbers.Integral):
                if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                    raise ValueError(f"{where} must be an integer, got {v!r}")
                if k != "seed" and v < 0:
                    raise ValueError(f"{where} must be >= 0, got {v!r}")
            elif isinstance(d, float):
                if isinstance(v, bool) or not isinstance(v, numbers.Real):
                    raise ValueError(f"{where} must be a number, got {v!r}")
                if not math.isfinite(float(v)) or float(v) < 0:
                    raise ValueError(f"{where} must be a finite number >= 0, got {v!r}")
            elif d is None and isinstance(v, numbers.Real) and not isinstance(v, bool):
                if not math.isfinite(float(v)):
                    raise ValueError(f"{where} must be a finite number, got {v!r}")

    def get_params(self) -> dict[str, Any]:
        """The constructor's hyper-parameters and their current values."""
        return {k: getattr(self, k) for k in self.param_names()}

    def set_params(self, **params) -> Solver:
        names = set(self.param_names())
        for k, v in params.items():
            if k not in names:
                raise TypeError(
                    f"{type(self).__name__} has no parameter {k!r}; has {sorted(names)}"
                )
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # ---- availability & support ----------------------------------------------------------
    @classmethod
    def is_available(cls) -> bool:
        """Whether the optional back-end is importable (override for optional back-ends)."""
        return True

    def check_supported(self, graph: CompiledGraph) -> None:
        """Raise :class:`UnsupportedGraph` with the reason if the graph is out of scope."""
        if self.binary_only and not graph.is_binary:
            raise UnsupportedGraph(
                f"solver {self.name!r} handles binary variables only; the graph has up to "
                f"{graph.max_states} states"
            )
        if self.max_arity is not None and graph.max_arity > self.max_arity:
            raise UnsupportedGraph(
                f"solver {self.name!r} handles factors of arity <= {self.max_arity}; the graph "
                f"has arity {graph.max_arity}"
            )
        if self.max_arity is not None and self.max_arity <= 2 and not graph.is_pairwise:
            raise UnsupportedGraph(
                f"solver {self.name!r} handles pairwise graphs only; the graph has a hard "
                "constraint of arity > 2"
            )
        if self.max_variables is not None and graph.n_variables > self.max_variables:
            raise UnsupportedGraph(
                f"solver {self.name!r} handles at most {self.max_variables} variables; the "
                f"graph has {graph.n_variables}"
            )

    def supports(self, graph: FactorGraph | CompiledGraph) -> bool:
        try:
            self.check_supported(_compiled(graph))
        except UnsupportedGraph:
            return False
        return True

    # ---- the call ------------------------------------------------------------------------
    def solve(
        self,
        graph: FactorGraph | CompiledGraph,
        *,
        init=None,
        callback: Callable[[TracePoint], bool | None] | None = None,
    ) -> SolveResult:
        """Solve ``graph``; see :class:`SolveResult` and the module docstring's contract.

        Parameters
        ----------
        graph : FactorGraph or CompiledGraph
        init : array_like of int [n], optional
            A starting labeling / hint (validated against the graph).
        callback : callable, optional
            Called with each :class:`TracePoint`; returning True asks the solver to stop.

        Raises
        ------
        ValueError
            A hyper-parameter out of range (the message names it and its value); a bad
            ``init``. :class:`UnsupportedGraph` (a ``ValueError``) when the graph is out of the
            solver's scope.
        """
        t0 = time.perf_counter()  # the time limit counts from here
        if not self.is_available():
            raise SolverUnavailable(f"solver {self.name!r}: its back-end is not installed")
        self.validate_params()
        g = _compiled(graph)
        run = Run(g, callback, getattr(self, "time_limit", None), start=t0)
        self.check_supported(g)
        init_l = None if init is None else g.check_labels(init)[0]
        if init_l is not None and np.ndim(init) != 1:
            raise ValueError("init must be a single labeling of shape [n]")
        from .feasibility import FeasibilityStatus, check

        feas = check(g, init=init_l, time_limit=run.time_left(), seed=_seed(self))
        if feas.status == FeasibilityStatus.INFEASIBLE:
            x0 = np.zeros(g.n_variables, np.int64) if init_l is None else init_l
            out = Outcome(
                x0, Status.INFEASIBLE, bound=np.inf, stop_reason=StopReason.COMPLETED,
                info={"feasibility_check": "INFEASIBLE"},
            )
        else:
            try:
                out = self._solve(g, init_l, run)
            except TimeLimitReached:
                out = _timed_out(g, run, init_l, feas.witness)
        return self._finish(g, run, out, feas.witness)

    def _finish(self, g: CompiledGraph, run: Run, out: Outcome, witness) -> SolveResult:
        """Enforce the contract on ``out`` and build the result."""
        notes: list[str] = []
        info = dict(out.info)
        labels = np.array(out.labels, dtype=np.int64).reshape(-1)
        labels = g.check_labels(labels)[0].copy()
        energy = float(g.energy(labels))
        status = Status(out.status)
        bound = None if out.bound is None else float(out.bound)
        if status != Status.INFEASIBLE and not np.isfinite(energy):
            if witness is not None:
                # the feasibility check found a feasible labeling: never return worse
                labels, energy = witness.copy(), float(g.energy(witness))
                info["labels_from"] = "feasibility_check"
                if status in (Status.OPTIMAL, Status.FEASIBLE):  # a dishonest claim
                    notes.append(f"{status.value} with infinite energy: the feasibility "
                                 "check's labeling returned")
                status = Status.FEASIBLE
            elif status in (Status.OPTIMAL, Status.FEASIBLE):
                notes.append(f"{status.value} claimed with infinite energy: UNKNOWN")
                status = Status.UNKNOWN
        if status == Status.INFEASIBLE and np.isfinite(energy):
            notes.append("INFEASIBLE claimed with a feasible labeling: FEASIBLE")
            status, bound = Status.FEASIBLE, None
        if status == Status.UNKNOWN and np.isfinite(energy):
            status = Status.FEASIBLE  # a finite energy is a feasible labeling
        if status == Status.INFEASIBLE:
            bound = np.inf
        else:
            if run.best_bound is not None and np.isfinite(run.best_bound):
                if bound is None or run.best_bound > bound:
                    bound = run.best_bound  # every reported bound is a proven one
            q = float(info.get("quantization_error", 0.0) or 0.0)
            tol = optimality_tolerance(energy, q)
            if bound is not None and np.isfinite(energy) and bound > energy:
                if bound - energy <= tol:
                    bound = energy  # rounding noise
                else:
                    notes.append(f"bound {bound!r} above the energy {energy!r}: dropped")
                    info["bound_dropped"] = bound
                    bound = None
            if bound is not None and not np.isfinite(energy) and bound == np.inf:
                bound = None  # infeasibility is not proven (status is not INFEASIBLE)
            if status == Status.OPTIMAL and (bound is None or energy - bound > tol):
                notes.append(
                    f"OPTIMAL claimed with bound {bound!r} farther than {tol:.3g} from the "
                    f"energy {energy!r}: FEASIBLE"
                )
                status = Status.FEASIBLE
        stop = out.stop_reason
        if stop is None:
            if run.stopped:
                stop = StopReason.CALLBACK
            elif run.time_limit is not None and run.elapsed() >= run.time_limit:
                stop = StopReason.TIME_LIMIT
            else:
                stop = StopReason.COMPLETED
        stop = StopReason(stop)
        if notes:
            info["contract"] = notes
        last = run.trace[-1] if run.trace else None
        if last is None or last.energy != min(energy, run.best_energy) or last.bound != bound:
            run.report(energy=energy, bound=bound)
        pers = None
        if out.persistent is not None:
            pers = np.asarray(out.persistent, dtype=bool).copy()
            pers.setflags(write=False)
        labels.setflags(write=False)
        seed = getattr(self, "seed", None)
        return SolveResult(
            labels=labels,
            energy=energy,
            bound=bound,
            status=status,
            wall_time=run.elapsed(),
            solver=self.name,
            seed=None if seed is None else int(seed),
            params=self.get_params(),
            trace=tuple(run.trace),
            persistent=pers,
            info=info,
            stop_reason=stop,
        )

    def _solve(self, graph: CompiledGraph, init: np.ndarray | None, run: Run) -> Outcome:
        raise NotImplementedError


def _seed(solver) -> int:
    seed = getattr(solver, "seed", 0)
    return 0 if seed is None else int(seed)


def _timed_out(g: CompiledGraph, run: Run, init, witness) -> Outcome:
    """What a run stopped by :class:`TimeLimitReached` returns: the best labeling reported,
    else the feasibility check's labeling, ``init`` or the unary argmin (the wrapper turns a
    finite energy into FEASIBLE, an infinite one into UNKNOWN)."""
    cands = [c for c in (run.best_labels, witness, init) if c is not None]
    cands.append(g.unary_argmin())
    best = min(cands, key=lambda c: float(g.energy(c)))
    return Outcome(best, Status.FEASIBLE, bound=run.best_bound, stop_reason=StopReason.TIME_LIMIT,
                   info={"timed_out": True})


def _compiled(graph) -> CompiledGraph:
    if isinstance(graph, CompiledGraph):
        return graph
    if isinstance(graph, FactorGraph):
        return graph.compile()
    raise TypeError(f"expected a FactorGraph or CompiledGraph, got {type(graph).__name__}")


# ---- registry ------------------------------------------------------------------------------
_REGISTRY: dict[str, type[Solver]] = {}


def register(cls: type[Solver]) -> type[Solver]:
    """Class decorator adding a :class:`Solver` subclass to the registry under ``cls.name``."""
    if not (isinstance(cls, type) and issubclass(cls, Solver)):
        raise TypeError("register expects a Solver subclass")
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        prev = _REGISTRY[cls.name]
        if (prev.__module__, prev.__qualname__) != (cls.__module__, cls.__qualname__):
            raise ValueError(f"solver name {cls.name!r} already registered by {prev.__qualname__}")
    _REGISTRY[cls.name] = cls
    return cls


def registered() -> list[str]:
    """Every registered solver name, available or not."""
    return sorted(_REGISTRY)


def available() -> list[str]:
    """Registered solvers whose back-ends are importable here."""
    return sorted(n for n, c in _REGISTRY.items() if c.is_available())


def get(name: str) -> type[Solver]:
    """The solver class registered under ``name``."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown solver {name!r}; registered: {', '.join(registered())}") from None


def solve(
    graph: FactorGraph | CompiledGraph,
    name: str,
    *,
    init=None,
    callback: Callable[[TracePoint], bool | None] | None = None,
    **params,
) -> SolveResult:
    """Solve ``graph`` with the registered solver ``name`` and hyper-parameters ``params``.

    Examples
    --------
    >>> import numpy as np, factors, solvers
    >>> g = factors.FactorGraph(); v = g.add_variables(3)
    >>> g.add_unaries(v, [[0, 1], [0, -1], [0, 2]])
    >>> r = solvers.solve(g, "bruteforce")
    >>> r.labels.tolist(), r.energy, r.status.value
    ([0, 1, 0], -1.0, 'OPTIMAL')
    """
    return get(name)(**params).solve(graph, init=init, callback=callback)
