"""The local-polytope integer program solved by HiGHS (``scipy.optimize.milp``).

This is the route the SeeThrough paper took (OpenGM's ILP with CPLEX). Columns: one per binary
variable (``mu(v, 1) = x_v``, ``mu(v, 0) = 1 - x_v``), a one-hot block per variable with more
states, and relaxed pair/higher-order indicators tied to them by marginalisation rows. Binary
pairwise terms use the compact form ``a + (c-a) x_i + (b-a) x_j + w y_ij`` with only the
constraints the sign of ``w`` needs (same LP value as the full local polytope). Hard
constraints are linear rows. :func:`lp_relaxation` solves the same program with integrality
dropped: the local-polytope (LP) bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from factors import CompiledGraph, FactorGraph

from .base import Outcome, Run, Solver, Status, StopReason, register

__all__ = ["LPCertificate", "LPRelaxation", "LocalPolytope", "MILP", "lp_certificate", "lp_relaxation"]


class LocalPolytope:
    """Sparse local-polytope program for a compiled graph.

    Attributes
    ----------
    c : float64 [m]
        Column costs; the objective is ``c @ z + offset``.
    A, lo, hi : sparse [r, m], float64 [r], float64 [r]
        Rows ``lo <= A z <= hi``.
    integer : int8 [m]
        1 on variable-indicator columns.
    """

    def __init__(self, g: CompiledGraph, check_time=None) -> None:
        self.g = g
        self._check = check_time or (lambda: None)  # polled in the per-factor loops
        n, ns = g.n_variables, g.n_states
        self._rows: list[np.ndarray] = []
        self._cols: list[np.ndarray] = []
        self._vals: list[np.ndarray] = []
        self._lo: list[np.ndarray] = []
        self._hi: list[np.ndarray] = []
        self.n_rows = 0
        # variable columns
        kc = max(g.max_states, 2)  # room for the binary pair of columns
        self.col_of = np.full((n, kc), -1, np.int64)
        self.coef_of = np.zeros((n, kc))
        self.const_of = np.zeros((n, kc))
        m = 0
        bin_v = np.flatnonzero(ns == 2)
        self.col_of[bin_v, 0] = self.col_of[bin_v, 1] = np.arange(len(bin_v))
        self.coef_of[bin_v, 0], self.coef_of[bin_v, 1] = -1.0, 1.0
        self.const_of[bin_v, 0] = 1.0
        m += len(bin_v)
        one_v = np.flatnonzero(ns == 1)
        self.const_of[one_v, 0] = 1.0
        for v in np.flatnonzero(ns > 2):
            k = int(ns[v])
            cols = np.arange(m, m + k)
            self.col_of[v, :k] = cols
            self.coef_of[v, :k] = 1.0
            m += k
            self._add_rows(np.zeros(k, np.int64), cols, np.ones(k), [1.0], [1.0])
        self.n_var_cols = m
        self._c = [np.zeros(m)]
        self.offset = float(g.constant)
        self.m = m
        self._objective_unary()
        self._pairwise()
        self._higher()
        self._hard()
        self.c = np.concatenate(self._c)
        self.integer = np.zeros(self.m, np.int8)
        self.integer[: self.n_var_cols] = 1
        r = np.concatenate(self._rows) if self._rows else np.zeros(0, np.int64)
        cc = np.concatenate(self._cols) if self._cols else np.zeros(0, np.int64)
        vv = np.concatenate(self._vals) if self._vals else np.zeros(0)
        self.A = sp.csr_array((vv, (r, cc)), shape=(self.n_rows, self.m))
        self.lo = np.concatenate(self._lo) if self._lo else np.zeros(0)
        self.hi = np.concatenate(self._hi) if self._hi else np.zeros(0)

    # -- helpers ---------------------------------------------------------------------------
    def _add_rows(self, local_rows, cols, vals, lo, hi) -> None:
        """Rows given with local indices 0..R-1; appended after the existing rows."""
        local_rows = np.asarray(local_rows, np.int64)
        self._rows.append(local_rows + self.n_rows)
        self._cols.append(np.asarray(cols, np.int64))
        self._vals.append(np.asarray(vals, np.float64))
        self._lo.append(np.asarray(lo, np.float64))
        self._hi.append(np.asarray(hi, np.float64))
        self.n_rows += len(lo)

    def _new_cols(self, cost: np.ndarray) -> np.ndarray:
        cols = np.arange(self.m, self.m + len(cost))
        self._c.append(np.asarray(cost, np.float64))
        self.m += len(cost)
        return cols

    def _lin_cost(self, v: np.ndarray, s: np.ndarray, w: np.ndarray) -> None:
        """Add ``w * mu(v, s)`` to the objective (vectorised)."""
        col, coef, const = self.col_of[v, s], self.coef_of[v, s], self.const_of[v, s]
        self.offset += float(np.sum(w * const))
        ok = col >= 0
        np.add.at(self._c[0], col[ok], (w * coef)[ok])

    def _marginal_rows(self, entry_cols: list[np.ndarray], v: np.ndarray, s: np.ndarray) -> None:
        """Rows ``sum(entry_cols[r]) - mu(v[r], s[r]) == 0``."""
        R = len(entry_cols)
        if not R:
            return
        lens = np.array([len(c) for c in entry_cols])
        rows = np.repeat(np.arange(R), lens)
        cols = np.concatenate(entry_cols)
        vals = np.ones(len(cols))
        col, coef, const = self.col_of[v, s], self.coef_of[v, s], self.const_of[v, s]
        ok = col >= 0
        rows = np.concatenate([rows, np.arange(R)[ok]])
        cols = np.concatenate([cols, col[ok]])
        vals = np.concatenate([vals, -coef[ok]])
        self._add_rows(rows, cols, vals, const, const)

    # -- terms -----------------------------------------------------------------------------
    def _objective_unary(self) -> None:
        g = self.g
        v, s = np.nonzero(g.state_mask)
        self._lin_cost(v, s, g.unary[v, s])

    def _pairwise(self) -> None:
        g = self.g
        E, P = g.merged_pairwise
        if not len(E):
            return
        ns = g.n_states
        ki, kj = ns[E[:, 0]], ns[E[:, 1]]
        # 1-state ends: the table is a unary on the other variable
        for e in np.flatnonzero((ki == 1) | (kj == 1)):
            i, j = E[e]
            if ki[e] == 1:
                s = np.arange(kj[e])
                self._lin_cost(np.full(len(s), j), s, P[e, 0, : kj[e]])
            else:
                s = np.arange(ki[e])
                self._lin_cost(np.full(len(s), i), s, P[e, : ki[e], 0])
        bb = np.flatnonzero((ki == 2) & (kj == 2))
        if len(bb):
            i, j = E[bb, 0], E[bb, 1]
            a, b, c, d = P[bb, 0, 0], P[bb, 0, 1], P[bb, 1, 0], P[bb, 1, 1]
            xi, xj = self.col_of[i, 1], self.col_of[j, 1]
            self.offset += float(a.sum())
            np.add.at(self._c[0], xi, c - a)
            np.add.at(self._c[0], xj, b - a)
            w = a - b - c + d
            pos, neg = np.flatnonzero(w > 0), np.flatnonzero(w < 0)
            if len(pos):
                y = self._new_cols(w[pos])
                R = len(pos)
                r = np.arange(R)
                # y - xi - xj >= -1
                self._add_rows(
                    np.concatenate([r, r, r]),
                    np.concatenate([y, xi[pos], xj[pos]]),
                    np.concatenate([np.ones(R), -np.ones(R), -np.ones(R)]),
                    -np.ones(R),
                    np.full(R, np.inf),
                )
            if len(neg):
                y = self._new_cols(w[neg])
                R = len(neg)
                r = np.arange(R)
                # y - xi <= 0 ; y - xj <= 0
                self._add_rows(
                    np.concatenate([r, r, r + R, r + R]),
                    np.concatenate([y, xi[neg], y, xj[neg]]),
                    np.concatenate([np.ones(R), -np.ones(R), np.ones(R), -np.ones(R)]),
                    np.full(2 * R, -np.inf),
                    np.zeros(2 * R),
                )
        gen = np.flatnonzero((ki >= 2) & (kj >= 2) & ((ki > 2) | (kj > 2)))
        entry_cols, mv, ms = [], [], []
        for c, e in enumerate(gen):
            if c % 64 == 0:
                self._check()
            i, j = E[e]
            Ki, Kj = int(ki[e]), int(kj[e])
            cols = self._new_cols(P[e, :Ki, :Kj].reshape(-1)).reshape(Ki, Kj)
            for s in range(Ki):
                entry_cols.append(cols[s, :])
                mv.append(i)
                ms.append(s)
            for s in range(Kj):
                entry_cols.append(cols[:, s])
                mv.append(j)
                ms.append(s)
        self._marginal_rows(entry_cols, np.array(mv, np.int64), np.array(ms, np.int64))

    def _higher(self) -> None:
        g = self.g
        ns = g.n_states
        entry_cols, mv, ms = [], [], []
        for grp in g.higher:
            for f in range(len(grp)):
                if f % 16 == 0:
                    self._check()
                scope = grp.scopes[f]
                shape = tuple(int(k) for k in ns[scope])
                sub = grp.tables[(f,) + tuple(slice(0, k) for k in shape)]
                cols = self._new_cols(sub.reshape(-1)).reshape(shape)
                for pos, v in enumerate(scope):
                    for s in range(shape[pos]):
                        entry_cols.append(np.take(cols, s, axis=pos).reshape(-1))
                        mv.append(v)
                        ms.append(s)
        self._marginal_rows(entry_cols, np.array(mv, np.int64), np.array(ms, np.int64))

    def _lit_rows(self, lv: np.ndarray, ls: np.ndarray, rhs: np.ndarray) -> None:
        """Rows ``sum_k mu(lv[r, k], ls[r, k]) <= rhs[r]`` (lv, ls: [R, a])."""
        R, a = lv.shape
        if not R:
            return
        col, coef, const = self.col_of[lv, ls], self.coef_of[lv, ls], self.const_of[lv, ls]
        rows = np.repeat(np.arange(R), a).reshape(R, a)
        ok = col >= 0
        self._add_rows(rows[ok], col[ok], coef[ok], np.full(R, -np.inf), rhs - const.sum(axis=1))

    def _hard(self) -> None:
        g = self.g
        for scopes, assign in g.forbidden:
            self._lit_rows(scopes, assign, np.full(len(scopes), scopes.shape[1] - 1.0))
        for grp in range(len(g.amo_ptr) - 1):
            sl = slice(int(g.amo_ptr[grp]), int(g.amo_ptr[grp + 1]))
            self._lit_rows(g.amo_vars[sl][None], g.amo_states[sl][None], np.ones(1))
        if len(g.excl_vars):
            self._lit_rows(g.excl_vars, g.excl_states, np.ones(len(g.excl_vars)))

    def labels(self, z: np.ndarray) -> np.ndarray:
        """Decode a (near-)integral solution: per variable the state of largest indicator."""
        mu = self.marginals(z)
        mu = np.where(self.g.state_mask, mu, -np.inf)
        return np.argmax(mu, axis=1).astype(np.int64)

    def marginals(self, z: np.ndarray) -> np.ndarray:
        """Variable marginals ``mu [n, K]`` of a (fractional) solution (0 on padded states)."""
        K = self.g.max_states
        if not len(z):
            z = np.zeros(1)
        col = self.col_of[:, :K]
        mu = np.where(col >= 0, self.coef_of[:, :K] * z[np.maximum(col, 0)], 0.0)
        return np.where(self.g.state_mask, mu + self.const_of[:, :K], 0.0)


def _run_highs(lp: LocalPolytope, integral: bool, time_limit, rel_gap, threads_seed):
    cons = [LinearConstraint(lp.A, lp.lo, lp.hi)] if lp.n_rows else None
    opts = {"disp": False}
    if time_limit is not None:
        opts["time_limit"] = max(float(time_limit), 1e-3)
    if integral:
        opts["mip_rel_gap"] = float(rel_gap)
    return milp(
        lp.c,
        integrality=lp.integer if integral else None,
        bounds=Bounds(0.0, 1.0),
        constraints=cons,
        options=opts,
    )


@dataclass(frozen=True)
class LPRelaxation:
    """The local-polytope LP: ``bound`` (None if not solved), marginals ``mu [n, K]``."""

    bound: float | None
    marginals: np.ndarray | None
    status: str


def lp_relaxation(graph: FactorGraph | CompiledGraph, *, time_limit: float | None = None):
    """Solve the local-polytope LP relaxation with HiGHS; its value lower-bounds the optimum.

    Hard constraints enter as their linear rows, so this bounds the constrained optimum;
    ``bound = inf`` when even the relaxation is infeasible.
    """
    g = graph.compile() if isinstance(graph, FactorGraph) else graph
    lp = LocalPolytope(g)
    if lp.m == 0:  # nothing to choose: every variable has one state
        x = np.zeros(g.n_variables, np.int64)
        e = float(g.energy(x))
        return LPRelaxation(
            e, lp.marginals(np.zeros(0)), "OPTIMAL" if np.isfinite(e) else "INFEASIBLE"
        )
    res = _run_highs(lp, False, time_limit, 0.0, None)
    if res.status == 0:
        return LPRelaxation(float(res.fun + lp.offset), lp.marginals(res.x), "OPTIMAL")
    if res.status == 2:
        return LPRelaxation(np.inf, None, "INFEASIBLE")
    return LPRelaxation(None, None, res.message)


@dataclass(frozen=True)
class LPCertificate:
    """:func:`lp_certificate`: a rigorous lower bound (None if the LP did not solve), the
    labeling decoded from the LP solution, HiGHS's message."""

    bound: float | None
    labels: np.ndarray | None
    status: str


def lp_certificate(graph: FactorGraph | CompiledGraph, *, time_limit: float | None = None) -> LPCertificate:
    """The local-polytope LP by HiGHS' dual simplex, with a bound that does not trust the LP
    solver's tolerances: from its row duals ``y`` (``<=`` rows' duals clipped to ``<= 0``), the
    Lagrangian ``y . b + sum_j min(0, (c - A^T y)_j) + offset`` (columns in ``[0, 1]``), a
    lower bound on the LP and so on the optimum for *any* ``y``. Where the LP is tight (the
    surface-labelling family) the decoded labeling meets it: a proof without branching.
    """
    import scipy.sparse as sps
    from scipy.optimize import linprog

    g = graph.compile() if isinstance(graph, FactorGraph) else graph
    lp = LocalPolytope(g)
    if lp.m == 0 or not lp.n_rows:
        return LPCertificate(None, None, "empty")
    A = sps.csr_matrix(lp.A)
    lo, hi = np.asarray(lp.lo, float), np.asarray(lp.hi, float)
    eq = lo == hi
    up = ~eq & np.isfinite(hi)
    dn = ~eq & np.isfinite(lo)
    A_ub = sps.vstack([A[up], -A[dn]]).tocsr() if (up.any() or dn.any()) else None
    b_ub = np.concatenate([hi[up], -lo[dn]]) if A_ub is not None else None
    # presolve off: on these programs (marginalisation rows only) HiGHS's presolve costs
    # more than it saves, 3-4x the dual simplex alone (surface labelling, 200k columns)
    opts = {"presolve": False}
    if time_limit is not None:
        opts["time_limit"] = max(float(time_limit), 1e-3)
    res = linprog(lp.c, A_eq=A[eq] if eq.any() else None, b_eq=lo[eq] if eq.any() else None,
                  A_ub=A_ub, b_ub=b_ub, bounds=(0.0, 1.0), method="highs-ds", options=opts)
    if res.status != 0 or res.x is None:
        return LPCertificate(None, None, str(res.message))
    red = np.asarray(lp.c, float).copy()
    bound = float(lp.offset)
    if eq.any():
        ye = np.asarray(res.eqlin.marginals, float)
        bound += float(ye @ lo[eq])
        red -= A[eq].T @ ye
    if A_ub is not None:
        yu = np.minimum(np.asarray(res.ineqlin.marginals, float), 0.0)
        bound += float(yu @ b_ub)
        red -= A_ub.T @ yu
    bound += float(np.minimum(red, 0.0).sum())
    return LPCertificate(bound, lp.labels(res.x), "OPTIMAL")


@register
class MILP(Solver):
    """HiGHS branch-and-cut on the local-polytope integer program (exact).

    Parameters
    ----------
    time_limit : float or None
    relative_gap : float
        HiGHS ``mip_rel_gap``; 0 (default) asks for a proof of optimality.
    seed : int or None
        Recorded only (scipy's HiGHS interface exposes no seed); HiGHS is deterministic.
    """

    name = "milp"
    exact = True

    def __init__(
        self, *, time_limit: float | None = None, relative_gap: float = 0.0, seed: int | None = None
    ) -> None:
        self.time_limit = time_limit
        self.relative_gap = relative_gap
        self.seed = seed

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        lp = LocalPolytope(graph, check_time=run.check_time)
        run.check_time()
        info = {"columns": lp.m, "rows": lp.n_rows, "build_time": run.elapsed()}
        if lp.m == 0:  # nothing to choose: every variable has one state
            x = np.zeros(graph.n_variables, np.int64)
            e = float(graph.energy(x))
            if not np.isfinite(e):
                return Outcome(x, Status.INFEASIBLE, info=info)
            return Outcome(x, Status.OPTIMAL, bound=e, info=info)
        left = run.time_left()
        if left is None:
            res = _run_highs(lp, True, None, self.relative_gap, None)
        else:
            # HiGHS overruns its own limit by seconds on large models (presolve, the LP of
            # the root): with a limit it runs in a child killed at the deadline
            from .child import ChildFailed, ChildTimeout, call_in_child

            try:
                res = call_in_child(
                    _run_highs, (lp, True, max(0.8 * left - 0.05, 1e-3), self.relative_gap, None),
                    timeout=max(0.0, left - 0.1),
                )
            except (ChildTimeout, ChildFailed) as exc:
                fb = init if init is not None else graph.unary_argmin()
                info["child"] = str(exc)
                return Outcome(fb, Status.UNKNOWN, info=info, stop_reason=StopReason.TIME_LIMIT)
        info["highs_status"] = int(res.status)
        info["highs_message"] = str(res.message)
        bound = getattr(res, "mip_dual_bound", None)
        bound = None if bound is None or not np.isfinite(bound) else float(bound + lp.offset)
        if res.status == 2:
            return Outcome(np.zeros(graph.n_variables, np.int64), Status.INFEASIBLE, info=info)
        if res.x is None:
            fb = init if init is not None else graph.unary_argmin()
            stop = StopReason.TIME_LIMIT if res.status == 1 else StopReason.COMPLETED
            return Outcome(fb, Status.UNKNOWN, bound=bound, info=info, stop_reason=stop)
        labels = lp.labels(res.x)
        if res.status == 0:
            st = Status.OPTIMAL if self.relative_gap == 0.0 else Status.FEASIBLE
            if st == Status.OPTIMAL:
                # HiGHS stops at its absolute gap tolerance (1e-6); report its dual bound
                bound = min(bound, float(res.fun + lp.offset)) if bound is not None else None
            return Outcome(labels, st, bound=bound, info=info)
        stop = StopReason.TIME_LIMIT if res.status == 1 else StopReason.COMPLETED
        return Outcome(labels, Status.FEASIBLE, bound=bound, info=info, stop_reason=stop)
