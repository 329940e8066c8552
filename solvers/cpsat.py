"""OR-Tools CP-SAT: exact MAP for any arity and number of states.

Encoding: a Boolean per binary variable (``x = 1`` is state 1), a one-hot block per variable
with more states. Binary pairwise terms become ``a + (c-a) x_i + (b-a) x_j + w y`` with
``y = x_i AND x_j`` linearised only on the side the sign of ``w`` needs (the tight
Boolean-quadric form); other tables get one Boolean per entry tied to the variables'
indicators by marginalisation equalities (the local polytope). Hard constraints are clauses and
at-most-one constraints. Energies go to integers through :func:`solvers.quantize`.

With one worker and ``linearization_level=2`` CP-SAT runs its LP relaxation in the search,
which is what proves the chair-shaped instances quickly; with default parameters on one or two
workers the LP worker never runs.
"""

from __future__ import annotations

import importlib.util

import numpy as np

from factors import CompiledGraph

from .base import Outcome, Run, Solver, Status, StopReason, register
from .quantize import DEFAULT_RESOLUTION, quantize

__all__ = ["CPSAT", "CpModelBuilder"]


class CpModelBuilder:
    """Translate a :class:`factors.CompiledGraph` into a CP-SAT model.

    Parameters
    ----------
    graph : CompiledGraph
    with_objective : bool
        Add the quantised energy as the objective (False: feasibility only).
    resolution : float
        Passed to :func:`solvers.quantize`.
    check_time : callable, optional
        Polled while building (e.g. :meth:`solvers.Run.check_time`, which raises when the
        time limit has passed): the Python loops over factors are the slow part on large
        multi-label models.
    """

    def __init__(
        self,
        graph: CompiledGraph,
        *,
        with_objective: bool = True,
        resolution: float = DEFAULT_RESOLUTION,
        check_time=None,
    ) -> None:
        from ortools.sat.python import cp_model

        self._check = check_time or (lambda: None)
        self.cp_model = cp_model
        self.graph = graph
        m = self.model = cp_model.CpModel()
        ns = graph.n_states
        self.binary: dict[int, object] = {}
        self.onehot: dict[int, list] = {}
        for v in range(graph.n_variables):
            if v % 512 == 0:
                self._check()
            k = int(ns[v])
            if k == 2:
                self.binary[v] = m.new_bool_var(f"x{v}")
            elif k > 2:
                bs = [m.new_bool_var(f"x{v}_{s}") for s in range(k)]
                m.add_exactly_one(bs)
                self.onehot[v] = bs
        self.quantized = None
        self.const_int = 0
        self._vars: list = []
        self._coefs: list = []
        if with_objective:
            self._objective(resolution)
        self._hard()

    # literal for "x_v == s": a bool var, its negation, or a Python bool for 1-state variables
    def lit(self, v: int, s: int):
        v, s = int(v), int(s)
        if v in self.binary:
            x = self.binary[v]
            return x if s == 1 else x.Not()
        if v in self.onehot:
            return self.onehot[v][s]
        return s == 0

    def _lin(self, v: int, s: int):
        """``x_v == s`` as (var or None, coef, const) for linear expressions."""
        v, s = int(v), int(s)
        if v in self.binary:
            return (self.binary[v], 1, 0) if s == 1 else (self.binary[v], -1, 1)
        if v in self.onehot:
            return (self.onehot[v][s], 1, 0)
        return (None, 0, 1 if s == 0 else 0)

    def _add_term(self, var, coef: int) -> None:
        if coef:
            self._vars.append(var)
            self._coefs.append(int(coef))

    def _marginal_eq(self, ys: list, v: int, s: int) -> None:
        var, c, k = self._lin(v, s)
        expr = sum(ys) if ys else 0
        if var is None:
            self.model.add(expr == k)
        else:
            self.model.add(expr == c * var + k)

    def _objective(self, resolution: float) -> None:
        g, m = self.graph, self.model
        edges, ptab = g.merged_pairwise
        arrays = [g.unary, ptab] + [grp.tables for grp in g.higher]
        q = self.quantized = quantize(arrays, resolution=resolution)
        qU, qP = q.values[0], q.values[1]
        qH = q.values[2:]
        ns = g.n_states
        const = 0
        # unaries
        for v in range(g.n_variables):
            if v % 512 == 0:
                self._check()
            k = int(ns[v])
            if k == 1:
                const += int(qU[v, 0])
            elif k == 2:
                const += int(qU[v, 0])
                self._add_term(self.binary[v], int(qU[v, 1] - qU[v, 0]))
            else:
                for s in range(k):
                    self._add_term(self.onehot[v][s], int(qU[v, s]))
        # pairwise
        for e in range(len(edges)):
            if e % 256 == 0:
                self._check()
            i, j = int(edges[e, 0]), int(edges[e, 1])
            ki, kj = int(ns[i]), int(ns[j])
            t = qP[e]
            if ki == 1 or kj == 1:
                # a 1-state end: the table is a unary on the other variable
                other, kk = (j, kj) if ki == 1 else (i, ki)
                row = t[0, :kj] if ki == 1 else t[:ki, 0]
                for s in range(kk):
                    var, c, k0 = self._lin(other, s)
                    const += int(row[s]) * k0
                    if var is not None:
                        self._add_term(var, int(row[s]) * c)
                continue
            if ki == 2 and kj == 2:
                a, b, c, d = (int(t[0, 0]), int(t[0, 1]), int(t[1, 0]), int(t[1, 1]))
                xi, xj = self.binary[i], self.binary[j]
                const += a
                self._add_term(xi, c - a)
                self._add_term(xj, b - a)
                w = a - b - c + d
                if w:
                    y = m.new_bool_var(f"y{i}_{j}")
                    self._add_term(y, w)
                    if w > 0:
                        m.add_bool_or([xi.Not(), xj.Not(), y])
                    else:
                        m.add_implication(y, xi)
                        m.add_implication(y, xj)
                continue
            ys = [[m.new_bool_var(f"y{i}_{j}_{a}_{b}") for b in range(kj)] for a in range(ki)]
            for a in range(ki):
                for b in range(kj):
                    self._add_term(ys[a][b], int(t[a, b]))
            for a in range(ki):
                self._marginal_eq(ys[a], i, a)
            for b in range(kj):
                self._marginal_eq([ys[a][b] for a in range(ki)], j, b)
        # higher order
        for grp, qt in zip(g.higher, qH, strict=True):
            for f in range(len(grp)):
                if f % 4 == 0:
                    self._check()
                scope = grp.scopes[f]
                shape = tuple(int(ns[v]) for v in scope)
                ents = list(np.ndindex(*shape))
                ys = [m.new_bool_var(f"h{f}_{n}") for n in range(len(ents))]
                m.add_exactly_one(ys)
                for y, ent in zip(ys, ents, strict=True):
                    self._add_term(y, int(qt[(f,) + ent]))
                for pos, v in enumerate(scope):
                    for s in range(shape[pos]):
                        self._marginal_eq(
                            [y for y, ent in zip(ys, ents, strict=True) if ent[pos] == s], v, s
                        )
        self.const_int = const
        if self._vars:
            m.minimize(self.cp_model.LinearExpr.weighted_sum(self._vars, self._coefs))

    def _hard(self) -> None:
        g, m = self.graph, self.model
        for scopes, assign in g.forbidden:
            for f in range(len(scopes)):
                if f % 256 == 0:
                    self._check()
                clause = [_neg(self.lit(v, s)) for v, s in zip(scopes[f], assign[f], strict=True)]
                m.add_bool_or(clause)
        for grp in range(len(g.amo_ptr) - 1):
            sl = slice(int(g.amo_ptr[grp]), int(g.amo_ptr[grp + 1]))
            lits = [self.lit(v, s) for v, s in zip(g.amo_vars[sl], g.amo_states[sl], strict=True)]
            m.add_at_most_one(lits)
        for k, ((a, b), (sa, sb)) in enumerate(zip(g.excl_vars, g.excl_states, strict=True)):
            if k % 256 == 0:
                self._check()
            m.add_bool_or([_neg(self.lit(a, sa)), _neg(self.lit(b, sb))])

    def add_hint(self, labels: np.ndarray) -> None:
        for v, x in self.binary.items():
            self.model.add_hint(x, bool(labels[v] == 1))
        for v, bs in self.onehot.items():
            for s, b in enumerate(bs):
                self.model.add_hint(b, bool(labels[v] == s))

    def labels(self, solver) -> np.ndarray:
        out = np.zeros(self.graph.n_variables, dtype=np.int64)
        for v, x in self.binary.items():
            out[v] = int(solver.boolean_value(x))
        for v, bs in self.onehot.items():
            out[v] = int(np.argmax([solver.boolean_value(b) for b in bs]))
        return out

    def to_energy(self, objective: float) -> float:
        """CP-SAT objective (integer units, without the constant) back to energy units."""
        q = self.quantized
        return float(self.graph.constant + (objective + self.const_int) / q.scale)


def _neg(lit):
    if isinstance(lit, (bool, np.bool_)):
        return not lit
    return lit.Not()


def _available() -> bool:
    return importlib.util.find_spec("ortools") is not None


@register
class CPSAT(Solver):
    """OR-Tools CP-SAT (exact; ``OPTIMAL`` only when CP-SAT proves it).

    Parameters
    ----------
    time_limit : float or None
        Seconds (None: no limit).
    num_workers : int
        CP-SAT search workers. 1 with ``linearization_level=2`` is the fast setting for
        pairwise binary energies; 8+ enables CP-SAT's portfolio.
    linearization_level : int
        0, 1 or 2 (2: the full LP relaxation inside the search).
    seed : int
        CP-SAT ``random_seed``.
    resolution : float
        Energy per integer step (see :func:`solvers.quantize`).
    use_hint : bool
        Pass ``init`` as a solution hint.
    relative_gap : float
        Stop when (energy - bound) / |energy| falls below this (0: prove optimality).
    log : bool
        Print CP-SAT's search log.
    repair_time_limit : float
        Where CP-SAT ends without any solution (time limit), the start (``init``, else the
        unary argmin) is returned made feasible by :func:`solvers.feasibility.repair` within
        this many seconds.
    max_deterministic_time : float or None
        CP-SAT's work limit (``max_deterministic_time``, in its deterministic seconds): with
        one worker the run, and where the limit stops it its answer, is the same on an idle
        and a loaded machine (stop reason ``iteration_limit``). None: no work limit.

    Notes
    -----
    The bound reported is CP-SAT's integer bound converted back to energy units minus the
    quantisation error (``info["quantization_error"]``), so it is a proven bound on the true
    floating-point optimum. ``OPTIMAL`` means optimal for the quantised energy; the true
    optimum is then within ``2 * quantization_error`` of the returned energy.
    """

    name = "cpsat"
    exact = True

    def __init__(
        self,
        *,
        time_limit: float | None = None,
        num_workers: int = 1,
        linearization_level: int = 2,
        seed: int = 0,
        resolution: float = DEFAULT_RESOLUTION,
        use_hint: bool = True,
        relative_gap: float = 0.0,
        log: bool = False,
        repair_time_limit: float = 5.0,
        max_deterministic_time: float | None = None,
    ) -> None:
        self.time_limit = time_limit
        self.max_deterministic_time = max_deterministic_time
        self.repair_time_limit = repair_time_limit
        self.num_workers = num_workers
        self.linearization_level = linearization_level
        self.seed = seed
        self.resolution = resolution
        self.use_hint = use_hint
        self.relative_gap = relative_gap
        self.log = log

    @classmethod
    def is_available(cls) -> bool:
        return _available()

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        from ortools.sat.python import cp_model

        b = CpModelBuilder(graph, resolution=self.resolution, check_time=run.check_time)
        if init is not None and self.use_hint:
            b.add_hint(init)
        solver = cp_model.CpSolver()
        p = solver.parameters
        p.num_workers = int(self.num_workers)
        p.linearization_level = int(self.linearization_level)
        p.random_seed = int(self.seed)
        p.log_search_progress = bool(self.log)
        if self.relative_gap:
            p.relative_gap_limit = float(self.relative_gap)
        if self.max_deterministic_time is not None:
            p.max_deterministic_time = float(self.max_deterministic_time)
        run.check_time()
        left = run.time_left()
        if left is not None:
            # what is left, less a margin for CP-SAT's start-up and the copy of the model
            p.max_time_in_seconds = max(0.9 * left - 0.05, 1e-3)
        err = b.quantized.max_error
        build_time = run.elapsed()

        class _CB(cp_model.CpSolverSolutionCallback):
            def on_solution_callback(cb) -> None:  # noqa: N805
                if run.report(
                    energy=b.to_energy(cb.objective_value),
                    bound=b.to_energy(cb.best_objective_bound) - err,
                ):
                    cb.stop_search()

        st = solver.solve(b.model, _CB())
        info = {
            "quantization_error": err,
            "scale": b.quantized.scale,
            "cpsat_status": solver.status_name(st),
            "build_time": build_time,
            "wall_time_cpsat": solver.wall_time,
        }
        if st == cp_model.INFEASIBLE:
            return Outcome(np.zeros(graph.n_variables, np.int64), Status.INFEASIBLE, info=info)
        if st in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            labels = b.labels(solver)
            bound = b.to_energy(solver.best_objective_bound) - err
            if st == cp_model.OPTIMAL:
                status, stop = Status.OPTIMAL, StopReason.COMPLETED
            elif run.stopped:
                status, stop = Status.FEASIBLE, StopReason.CALLBACK
            elif self.relative_gap:
                status, stop = Status.FEASIBLE, StopReason.COMPLETED
            elif self._work_limited(solver):
                status, stop = Status.FEASIBLE, StopReason.ITERATION_LIMIT
            else:
                status, stop = Status.FEASIBLE, StopReason.TIME_LIMIT
            return Outcome(labels, status, bound=bound, info=info, stop_reason=stop)
        # no solution in time: the start (or unary argmin) made feasible, so the labels returned
        # never break a hard constraint the caller did not see broken
        fallback = init if init is not None else graph.unary_argmin()
        left = run.time_left()
        if not graph.is_feasible(fallback) and (left is None or left > 0.05):
            from .feasibility import RepairStatus, repair

            rtl = self.repair_time_limit if left is None else min(self.repair_time_limit, left)
            fixed, rs = repair(graph, fallback, time_limit=rtl, seed=self.seed)
            info["repaired"] = rs.value
            if rs == RepairStatus.FEASIBLE:
                fallback = fixed
        # finite energy: FEASIBLE, else UNKNOWN (the wrapper decides from the energy)
        if self._work_limited(solver):
            stop = StopReason.ITERATION_LIMIT
        else:
            stop = StopReason.TIME_LIMIT if run.time_limit is not None else None
        return Outcome(fallback, Status.UNKNOWN, info=info, stop_reason=stop)

    def _work_limited(self, solver) -> bool:
        """CP-SAT stopped on its deterministic work limit (not the clock)."""
        lim = self.max_deterministic_time
        return lim is not None and solver.deterministic_time >= 0.99 * float(lim)
