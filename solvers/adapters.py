"""Adapters to outside solvers, optional extras that report themselves unavailable when their
package is missing: pgmpy (its Mplp, as a reference), toulbar2 (``pytoulbar2``), ``thinqpbo``.

Install the extras with ``pip install "seethrough-pgm[toulbar2]"`` / ``[thinqpbo]``.

pgmpy's Mplp and toulbar2 cannot be stopped at a wall-clock deadline from Python (toulbar2's
own timer counts whole CPU seconds), so both run in a forked child stopped at the time limit
(:mod:`solvers.child`); a child stopped before it answered leaves the best labeling known
here (the feasibility check's, else the unary argmin: ``FEASIBLE`` if finite, else
``UNKNOWN``).
"""

from __future__ import annotations

import importlib.util
import math
import signal
import time

import numpy as np

from factors import CompiledGraph

from .base import Outcome, Run, Solver, Status, StopReason, register
from .child import ChildFailed, ChildTimeout, call_in_child
from .pairwise import ensure_feasible, pairwise_problem, penalised

__all__ = ["PgmpyMplp", "Toulbar2", "ThinQPBO"]


def _has(mod: str) -> bool:
    return importlib.util.find_spec(mod) is not None


def _in_child(fn, args, run: Run, graph: CompiledGraph, init, interrupt=None) -> Outcome:
    """``fn(*args) -> Outcome`` in a child stopped at the run's limit (0.1 s kept to return);
    without a limit, here. ``interrupt``: (signal, seconds) sent before the kill."""
    left = run.time_left()
    if left is None:
        return fn(*args)
    try:
        return call_in_child(fn, args, timeout=max(0.0, left - 0.1), interrupt=interrupt)
    except (ChildTimeout, ChildFailed) as exc:
        x = init if init is not None else graph.unary_argmin()
        stop = StopReason.TIME_LIMIT if isinstance(exc, ChildTimeout) else StopReason.COMPLETED
        return Outcome(x, Status.UNKNOWN, info={"child": str(exc)}, stop_reason=stop)


@register
class PgmpyMplp(Solver):
    """pgmpy's ``Mplp`` (max-product LP message passing) on the graph as a Markov network.

    pgmpy maximises products of potentials: energies go in as ``exp(-E)`` factors. Its
    labelling is scored by our graph; no bound is reported (pgmpy's is not exposed as one).
    Hard constraints as the stated penalty, then repair.

    Parameters
    ----------
    max_iterations : int
    tighten_triplet : bool
    penalty : "auto" or float
    time_limit : float or None
        The child running pgmpy is killed at the limit.
    """

    name = "pgmpy_mplp"
    exact = False
    max_arity = 2

    def __init__(
        self,
        *,
        max_iterations: int = 100,
        tighten_triplet: bool = False,
        penalty: float | str = "auto",
        time_limit: float | None = None,
    ):
        self.max_iterations = max_iterations
        self.tighten_triplet = tighten_triplet
        self.penalty = penalty
        self.time_limit = time_limit

    @classmethod
    def is_available(cls) -> bool:
        return _has("pgmpy")

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        # pgmpy is imported in the child (its import alone can take seconds: inside the limit)
        return _in_child(self._mplp, (graph,), run, graph, init)

    def _mplp(self, graph: CompiledGraph) -> Outcome:
        import warnings

        from pgmpy.factors.discrete import DiscreteFactor
        from pgmpy.inference import Mplp
        from pgmpy.models import DiscreteMarkovNetwork

        p = pairwise_problem(graph, "pgmpy_mplp")
        unary, edges, tables, P = penalised(p, self.penalty)
        names = [f"x{i}" for i in range(p.n)]
        m = DiscreteMarkovNetwork()
        m.add_nodes_from(names)
        facs = []
        for i in range(p.n):
            k = int(p.n_states[i])
            u = unary[i, :k] - unary[i, :k].min()
            facs.append(DiscreteFactor([names[i]], [k], np.exp(-u)))
        for (a, b), t in zip(edges.tolist(), tables, strict=True):
            ka, kb = int(p.n_states[a]), int(p.n_states[b])
            tt = t[:ka, :kb] - t[:ka, :kb].min()
            m.add_edge(names[a], names[b])
            facs.append(DiscreteFactor([names[a], names[b]], [ka, kb], np.exp(-tt)))
        m.add_factors(*facs)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = Mplp(m).map_query(
                init_iter=self.max_iterations, later_iter=self.max_iterations,
                tighten_triplet=self.tighten_triplet, max_triplets=5 if self.tighten_triplet else 0,
            )
        x = np.array([int(res.get(nm, 0)) for nm in names], dtype=np.int64)
        x, infeasible = ensure_feasible(graph, p, x, unary, edges, tables)
        info = {"hard_constraints": "penalty+repair", "penalty": P} if p.has_hard else {}
        return Outcome(x, status=Status.INFEASIBLE if infeasible else Status.FEASIBLE, info=info,
                       stop_reason=StopReason.COMPLETED)


@register
class Toulbar2(Solver):
    """toulbar2 (exact weighted CSP branch and bound) through ``pytoulbar2``; optional extra.

    The model is built in bulk (``AddFunctions`` per arity and table shape); hard constraints
    are toulbar2's hard costs (``inf``, its top), one merged table per scope; ``OPTIMAL`` only
    when toulbar2's dual bound meets its solution's cost, the bound reported is that dual
    bound less the rounding error of the costs (``resolution`` per entry).

    Parameters
    ----------
    time_limit : float or None
        Wall-clock seconds; toulbar2 runs in a child process killed at the limit.
    resolution : float
        Energy per cost unit, a power of ten (toulbar2 keeps ``-log10(resolution)`` decimal
        digits of each cost).
    seed : int
    """

    name = "toulbar2"
    exact = True

    def __init__(self, *, time_limit: float | None = None, resolution: float = 1e-6, seed: int = 1):
        self.time_limit = time_limit
        self.resolution = resolution
        self.seed = seed

    @classmethod
    def is_available(cls) -> bool:
        return _has("pytoulbar2")

    def validate_params(self) -> None:
        super().validate_params()
        if not 1e-9 <= float(self.resolution) <= 1.0:
            raise ValueError(
                f"solver 'toulbar2': parameter resolution must be in [1e-9, 1], got {self.resolution!r}"
            )

    def _digits(self) -> int:
        return int(round(-math.log10(float(self.resolution))))

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        left = run.time_left()
        if left is None:
            return _toulbar2_solve(graph, self._digits(), int(self.seed), 0, None)
        # toulbar2's own timer counts whole CPU seconds (late under load); it also installs
        # the SIGVTALRM handler that stops the search gracefully, which is what the parent
        # sends 0.3 s before the wall-clock kill, so the incumbent comes back
        cpu = max(1, math.ceil(left))
        poke = max(0.0, left - 0.35)
        stop_at = time.time() + poke
        return _in_child(_toulbar2_solve, (graph, self._digits(), int(self.seed), cpu, stop_at),
                         run, graph, init, interrupt=(signal.SIGVTALRM, poke))


def _toulbar2_model(graph: CompiledGraph):
    """Bulk arrays for toulbar2: ``groups`` of ``(scopes [F, a], tables [F, k1..ka])`` with
    hard constraints folded in as ``inf`` (pairs and singles merged into the soft tables of
    the same scope; higher-arity forbidden tuples as their own tables, one per scope)."""
    K = graph.n_states
    n = graph.n_variables
    un = np.where(graph.state_mask, graph.unary, np.inf)
    edges, ptab = graph.merged_pairwise
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    ptab = np.array(ptab, dtype=float)
    hv, hs = graph.hard_pairs
    single = hv[:, 0] == hv[:, 1]
    un[hv[single, 0], hs[single, 0]] = np.inf
    # hard pairs onto pair tables: existing edges where they match, new (zero) tables else
    a, b, sa, sb = hv[~single, 0], hv[~single, 1], hs[~single, 0], hs[~single, 1]
    sw = a > b
    a, b, sa, sb = np.where(sw, b, a), np.where(sw, a, b), np.where(sw, sb, sa), np.where(sw, sa, sb)
    key_e = edges[:, 0] * max(n, 1) + edges[:, 1]
    key_h = a * max(n, 1) + b
    new = np.setdiff1d(np.unique(key_h), key_e)
    if len(new):
        Km = ptab.shape[1] if len(ptab) else graph.max_states
        edges = np.concatenate([edges, np.stack([new // max(n, 1), new % max(n, 1)], 1)])
        ptab = np.concatenate([ptab.reshape(-1, Km, Km), np.zeros((len(new), Km, Km))])
        key_e = edges[:, 0] * max(n, 1) + edges[:, 1]
    if len(key_h):
        order = np.argsort(key_e)
        pos = order[np.searchsorted(key_e[order], key_h)]
        ptab[pos, sa, sb] = np.inf
    groups = []
    groups.append((np.arange(n)[:, None], un))  # unaries (sliced per state count below)
    groups.append((edges, ptab))
    for grp in graph.higher:
        if len(grp):
            groups.append((np.asarray(grp.scopes), np.asarray(grp.tables)))
    for scopes, assign in graph.forbidden:
        if len(scopes) and scopes.shape[1] > 2:
            Km = graph.max_states
            t = np.zeros((len(scopes),) + (Km,) * scopes.shape[1])
            t[(np.arange(len(scopes)),) + tuple(assign.T)] = np.inf
            groups.append((np.asarray(scopes), t))
    out = []
    for scopes, tables in groups:
        if not len(scopes):
            continue
        shapes = K[scopes]
        ushape, inv = np.unique(shapes, axis=0, return_inverse=True)
        for u, shp in enumerate(ushape):
            rows = np.flatnonzero(inv.reshape(-1) == u)
            sl = (rows,) + tuple(slice(0, int(k)) for k in shp)
            out.append((scopes[rows], np.ascontiguousarray(tables[sl])))
    return out


def _toulbar2_solve(graph: CompiledGraph, resolution: int, seed: int, cpu: int, stop_at=None) -> Outcome:
    """Runs in the child: build in bulk, solve, read toulbar2's status and dual bound.

    ``cpu``: toulbar2's CPU-second timer (0: none); ``stop_at``: the ``time.time()`` at which
    the parent interrupts the search (a run still going then is not a completed one)."""
    import pytoulbar2

    n = graph.n_variables
    cfn = pytoulbar2.CFN(ubinit=None, resolution=resolution, seed=seed, verbose=-1)
    for v in range(n):
        cfn.AddVariable(f"x{v}", range(int(graph.n_states[v])))
    n_tables = 0
    try:
        for scopes, tables in _toulbar2_model(graph):
            n_tables += len(scopes)
            a = scopes.shape[1]
            if a == 1 and tables.shape[1] > 1:
                cfn.AddFunctions(np.ascontiguousarray(scopes[:, 0], dtype=np.int64),
                                 np.ascontiguousarray(tables, dtype=np.float64))
            elif a in (2, 3) and min(tables.shape[1:]) > 1:
                cfn.AddFunctions(np.ascontiguousarray(scopes, dtype=np.int64),
                                 np.ascontiguousarray(tables, dtype=np.float64))
            else:  # arity > 3 or a one-state variable in the scope: one call per table
                for sc, t in zip(scopes.tolist(), tables, strict=True):
                    flat = t.ravel()
                    if np.all(flat == flat[0]) and np.isfinite(flat[0]):
                        cfn.AddFunction([], float(flat[0]))
                    elif flat.size == 1:
                        cfn.AddFunction([], float(flat[0]))
                    else:
                        cfn.AddFunction(sc, flat.tolist())
    except cfn.Contradiction:
        # toulbar2 found the hard costs contradictory while posting them
        return Outcome(np.zeros(n, np.int64), Status.INFEASIBLE, bound=np.inf,
                       info={"toulbar2": "contradiction while posting"},
                       stop_reason=StopReason.COMPLETED)
    if graph.constant:
        cfn.AddFunction([], float(graph.constant))
    c0 = time.process_time()
    sol = cfn.Solve(timeLimit=int(cpu))
    used = time.process_time() - c0
    # Solve() hides toulbar2's own "search completed" flag; only its CPU timer and the
    # parent's interrupt stop it early, so a search that ended before both ran to its end
    # (optimum proven, or no solution exists); near either, it counts as interrupted (the
    # safe side). GetDDualBound() is a valid lower bound but not updated once the search
    # completes, so it is used only for unfinished runs.
    completed = (cpu == 0 or used < 0.95 * cpu) and (stop_at is None or time.time() < stop_at - 0.02)
    dual = float(cfn.GetDDualBound())
    # costs are rounded to 10**-resolution per entry: the optimum of the rounded problem is
    # within half a unit per table of the true one
    q = 0.5 * 10.0 ** (-resolution) * (n_tables + 1)
    info = {"quantization_error": q, "toulbar2_dual_bound": dual,
            "toulbar2_nodes": int(cfn.GetNbNodes()), "toulbar2_cpu": used}
    finite_dual = dual - q if abs(dual) < 1e12 else None  # toulbar2's top means "no bound"
    if sol is None:
        if completed:
            return Outcome(np.zeros(n, np.int64), Status.INFEASIBLE, bound=np.inf, info=info,
                           stop_reason=StopReason.COMPLETED)
        return Outcome(graph.unary_argmin(), Status.UNKNOWN, bound=finite_dual, info=info,
                       stop_reason=StopReason.TIME_LIMIT)
    x = np.asarray(sol[0], dtype=np.int64)
    ub = float(sol[1])
    info["toulbar2_cost"] = ub
    if completed:
        return Outcome(x, Status.OPTIMAL, bound=ub - q, info=info, stop_reason=StopReason.COMPLETED)
    return Outcome(x, Status.FEASIBLE, bound=finite_dual, info=info, stop_reason=StopReason.TIME_LIMIT)


@register
class ThinQPBO(Solver):
    """The ``thinqpbo`` wrapper of the C++ QPBO (persistencies only, completed with zeros);
    optional extra, for comparison with :class:`solvers.qpbo.QPBO`.

    Parameters
    ----------
    scale : float
        Integer units per energy unit (lowered when the energy would overflow C++ ints).

    Hard constraints enter as the exact finite penalty; an infeasible completion is repaired.
    Persistencies are those of the rounded energy (no quantisation error is reported, so no
    bound either).
    """

    name = "thinqpbo"
    exact = False
    max_arity = 2
    binary_only = True

    def __init__(self, *, scale: float = 1e4):
        self.scale = scale

    @classmethod
    def is_available(cls) -> bool:
        return _has("thinqpbo")

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        import thinqpbo as tq

        p = pairwise_problem(graph, "thinqpbo")
        # hard constraints as the exact finite penalty (any violating labeling costs more than
        # every feasible one), so thinqpbo's persistencies hold for the constrained problem
        unary, edges, tables, P = penalised(p)
        q = tq.QPBOInt()
        q.add_node(p.n)
        # C++ ints: keep every term within 2**30 / (number of terms) so sums cannot overflow
        top = float(max(np.abs(unary).max(initial=0.0), np.abs(tables).max(initial=0.0)))
        cap = (2**30) / max(1.0, 4.0 * (p.n + len(edges))) / max(top, 1e-300)
        s = min(float(self.scale), cap)
        for i in range(p.n):
            q.add_unary_term(i, int(round(unary[i, 0] * s)), int(round(unary[i, 1] * s)))
        for (a, b), t in zip(edges.tolist(), tables, strict=True):
            q.add_pairwise_term(a, b, *(int(round(v * s)) for v in t.ravel()))
        q.solve()
        q.compute_weak_persistencies()
        lab = np.array([q.get_label(i) for i in range(p.n)])
        pers = lab >= 0
        x = np.where(pers, lab, 0).astype(np.int64)
        info = {"scale": s}
        if p.has_hard:
            info.update(hard_constraints="penalty+repair", penalty=P)
            if not graph.is_feasible(x):
                x, infeasible = ensure_feasible(graph, p, x, unary, edges, tables,
                                                time_limit=run.time_left())
                pers = None  # the completion moved persistent labels: claim none
                if infeasible:
                    return Outcome(x, status=Status.INFEASIBLE, info=info)
        # finite energy: FEASIBLE; a labeling still breaking a constraint: UNKNOWN
        status = Status.FEASIBLE if np.isfinite(graph.energy(x)) else Status.UNKNOWN
        return Outcome(x, status=status, persistent=pers, info=info)
