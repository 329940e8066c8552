"""MPLP: block-coordinate ascent on the LP dual of a factor graph of any arity, with a
certified lower bound.

The dual variables are messages ``lam[f, j, s]`` from factor ``f`` to the ``j``-th variable of
its scope. They reparametrise the energy without changing it::

    phi_i(s)  = U_i(s) + sum_{f ∋ i} lam[f, i, s]            (variable beliefs)
    psi_f(x)  = T_f(x) - sum_{j in f}  lam[f, j, x_j]         (factor remainders)
    E(x)      = constant + sum_i phi_i(x_i) + sum_f psi_f(x_f)

so ``bound(lam) = constant + sum_i min phi_i + sum_f min psi_f`` is a lower bound on the
minimum for *any* messages: the bound is computed from the stored messages, never trusted from
the updates. Hard constraints enter as a large finite cost ``big`` (a relaxation: every energy
with ``big`` is at most the energy with ``inf``, so the bound stays valid).

The update of one factor is MPLP's star update (Globerson & Jaakkola 2007, generalised by
Sontag et al. 2008 to clusters): with ``r_j = phi_j - lam[f, j]`` and
``A(x) = T_f(x) + sum_j r_j(x_j)``, set ``phi_j := min-marginal_j(A) / a``; this is the best
the factor's own messages can do. Factors are coloured so that no two in one colour share a
variable, and a whole colour is updated at once (vectorised), which is exactly the sequential
algorithm; the bound never decreases.

:class:`MPLP` (registered ``"mplp"``) runs it, decodes the beliefs and polishes the labeling
with ICM; :func:`dual_problem`, :func:`run_mplp` and :func:`reduced_costs` are used by
``hybrid`` for its bound and its label pruning.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from factors import CompiledGraph

from .base import Outcome, Run, Solver, Status, StopReason, register
from .icm import color_classes

__all__ = ["MPLP", "DualProblem", "dual_bound", "dual_problem", "reduced_costs", "run_mplp"]


@dataclass
class DualProblem:
    """The factor graph as arrays for message passing (built by :func:`dual_problem`).

    ``unary [n, K]`` has ``big`` on padded and forbidden states; each group is one arity:
    ``scopes [F, a]`` (strictly ascending, each scope once), ``tables [F, K, ..., K]`` (soft
    energy plus ``big`` on forbidden joint states), ``hard`` (the forbidden mask, or None) and
    ``classes`` (factor indices, no two sharing a variable).
    """

    n_states: np.ndarray
    unary: np.ndarray
    groups: list
    big: float
    constant: float
    lam: list = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(len(self.n_states))

    @property
    def K(self) -> int:
        return int(self.unary.shape[1]) if self.unary.ndim == 2 else 1


@dataclass
class FactorGroup:
    scopes: np.ndarray
    tables: np.ndarray
    hard: np.ndarray | None
    classes: list


def _merge(scopes, tables, hard_scopes, hard_states, K):
    """One table per distinct scope: soft tables summed, hard states marked."""
    a = scopes.shape[1] if len(scopes) else hard_scopes.shape[1]
    allsc = np.concatenate([scopes.reshape(-1, a), hard_scopes.reshape(-1, a)])
    if not len(allsc):
        return None
    uniq, inv = np.unique(allsc, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    F = len(uniq)
    tab = np.zeros((F,) + (K,) * a)
    ns = len(scopes)
    if ns:
        np.add.at(tab, inv[:ns], tables)
    hard = None
    if len(hard_scopes):
        hard = np.zeros((F,) + (K,) * a, dtype=bool)
        idx = (inv[ns:],) + tuple(hard_states[:, j] for j in range(a))
        hard[idx] = True
    return uniq, tab, hard


def dual_problem(
    graph: CompiledGraph, *, big: float | None = None, seed: int = 0, absorb: bool = True
) -> DualProblem:
    """The message-passing arrays of ``graph`` (hard constraints as cost ``big``).

    ``absorb``: a pairwise table whose two variables share a higher-order factor is added into
    that factor (same energy, fewer and larger blocks: a tighter and faster ascent).
    """
    n, K = graph.n_variables, max(graph.max_states, 1)
    unary = np.array(graph.unary, dtype=float).reshape(n, K)
    soft_scale = float(np.ptp(unary, axis=1).sum()) if n else 0.0
    if len(graph.edges):
        soft_scale += float(np.ptp(graph.pairwise.reshape(len(graph.edges), -1), axis=1).sum())
    for g in graph.higher:
        if len(g):
            soft_scale += float(np.ptp(g.tables.reshape(len(g), -1), axis=1).sum())
    if big is None:
        big = 1e3 * (1.0 + soft_scale)
    bad_u = ~graph.state_mask
    hv, hs = graph.hard_pairs
    single = hv[:, 0] == hv[:, 1]
    bad_u[hv[single, 0], hs[single, 0]] = True
    unary = np.where(bad_u, big, unary)
    # pairwise: soft edges + hard pairs (canonical order)
    hp, hps = hv[~single], hs[~single]
    sw = hp[:, 0] > hp[:, 1]
    hp = np.where(sw[:, None], hp[:, ::-1], hp)
    hps = np.where(sw[:, None], hps[:, ::-1], hps)
    specs = {2: (np.asarray(graph.edges).reshape(-1, 2), np.asarray(graph.pairwise).reshape(-1, K, K), hp, hps)}
    for g in graph.higher:
        if len(g):
            specs[g.arity] = (np.asarray(g.scopes), np.asarray(g.tables), np.zeros((0, g.arity), np.int64),
                              np.zeros((0, g.arity), np.int64))
    for sc, asg in graph.forbidden:
        a = sc.shape[1]
        if a <= 2 or not len(sc):
            continue  # arity 1-2 came with hard_pairs
        s0, t0, h0, a0 = specs.get(a, (np.zeros((0, a), np.int64), np.zeros((0,) + (K,) * a),
                                        np.zeros((0, a), np.int64), np.zeros((0, a), np.int64)))
        specs[a] = (s0, t0, np.concatenate([h0, sc]), np.concatenate([a0, asg]))
    merged = {}
    for a in sorted(specs):
        m = _merge(*specs[a], K)
        if m is not None:
            merged[a] = m
    if absorb:
        _absorb(merged, K)
    groups = []
    for a in sorted(merged):
        m = merged[a]
        if m is None:
            continue
        sc, tab, hard = m
        if hard is not None:
            tab = np.where(hard, big, tab)
        # colour the factors: two conflict when they share a variable
        F = len(sc)
        inc_f = np.repeat(np.arange(F), a)
        inc_v = sc.reshape(-1)
        o = np.argsort(inc_v, kind="stable")
        fv, vv = inc_f[o], inc_v[o]
        starts = np.flatnonzero(np.r_[True, vv[1:] != vv[:-1]])
        ends = np.r_[starts[1:], len(vv)]
        pairs = []
        for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
            if e - s > 1:
                i, j = np.triu_indices(e - s, 1)
                pairs.append(np.stack([fv[s:e][i], fv[s:e][j]], 1))
        pairs = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
        classes = color_classes(F, pairs, seed)
        groups.append(FactorGroup(sc, tab, hard, classes))
    dp = DualProblem(np.asarray(graph.n_states), unary, groups, float(big), float(graph.constant))
    dp.lam = [np.zeros((len(g.scopes), g.scopes.shape[1], K)) for g in groups]
    return dp


def _absorb(merged: dict, K: int) -> None:
    """Move pairwise tables into a higher-order factor holding both their variables."""
    if 2 not in merged or not any(a > 2 for a in merged):
        return
    sc2, tab2, hard2 = merged[2]
    keep = np.ones(len(sc2), bool)
    nmax = int(max(sc.max() for sc, _, _ in merged.values())) + 1
    key2 = sc2[:, 0] * nmax + sc2[:, 1]
    for a in sorted(k for k in merged if k > 2):
        sc, tab, hard = merged[a]
        tab = tab.copy()
        for p in range(a):
            for q in range(p + 1, a):
                kk = sc[:, p] * nmax + sc[:, q]
                # first factor per pair key
                uk, first = np.unique(kk, return_index=True)
                pos = np.searchsorted(uk, key2)
                pos = np.minimum(pos, len(uk) - 1)
                hit = keep & (uk[pos] == key2)
                e = np.flatnonzero(hit)
                if not len(e):
                    continue
                f = first[pos[e]]
                shape = [len(e)] + [1] * a
                shape[p + 1], shape[q + 1] = K, K
                add = tab2[e].reshape(shape)
                np.add.at(tab, f, np.broadcast_to(add, (len(e),) + (K,) * a))
                if hard2 is not None:
                    hh = np.broadcast_to(hard2[e].reshape(shape), (len(e),) + (K,) * a)
                    if hard is None:
                        hard = np.zeros(tab.shape, bool)
                    np.logical_or.at(hard, f, hh)
                keep[e] = False
        merged[a] = (sc, tab, hard)
    if keep.all():
        return
    merged[2] = (sc2[keep], tab2[keep], None if hard2 is None else hard2[keep]) if keep.any() else None


def _beliefs(dp: DualProblem) -> np.ndarray:
    phi = dp.unary.copy()
    for g, lam in zip(dp.groups, dp.lam, strict=True):
        a = g.scopes.shape[1]
        for j in range(a):
            np.add.at(phi, g.scopes[:, j], lam[:, j])
    return phi


def _remainder(g: FactorGroup, lam: np.ndarray, rows=None) -> np.ndarray:
    T = g.tables if rows is None else g.tables[rows]
    L = lam if rows is None else lam[rows]
    a = g.scopes.shape[1]
    psi = T.copy()
    for j in range(a):
        shape = [len(psi)] + [1] * a
        shape[j + 1] = -1
        psi -= L[:, j].reshape(shape)
    return psi


def dual_bound(dp: DualProblem, phi: np.ndarray | None = None) -> float:
    """The certified lower bound of the current messages (recomputed from them)."""
    if phi is None:
        phi = _beliefs(dp)
    b = dp.constant + float(phi.min(axis=1).sum()) if dp.n else dp.constant
    for g, lam in zip(dp.groups, dp.lam, strict=True):
        if len(g.scopes):
            b += float(_remainder(g, lam).reshape(len(g.scopes), -1).min(axis=1).sum())
    return b


def _sweep(dp: DualProblem, phi: np.ndarray, reverse: bool) -> None:
    order = range(len(dp.groups))
    for gi in (reversed(order) if reverse else order):
        g, lam = dp.groups[gi], dp.lam[gi]
        a = g.scopes.shape[1]
        classes = g.classes[::-1] if reverse else g.classes
        for cls in classes:
            S = g.scopes[cls]
            L = lam[cls]
            r = phi[S] - L  # [F, a, K]
            A = g.tables[cls].copy()
            for j in range(a):
                shape = [len(cls)] + [1] * a
                shape[j + 1] = -1
                A += r[:, j].reshape(shape)
            new = np.empty_like(L)
            for j in range(a):
                axes = tuple(k + 1 for k in range(a) if k != j)
                new[:, j] = A.min(axis=axes) / a - r[:, j]
            # a variable occurs once per class: plain fancy-index update
            phi[S.reshape(-1)] += (new - L).reshape(-1, phi.shape[1])
            lam[cls] = new


def _stop_sweeps(hist, phi, k, upper, tol, on_sweep, t0, time_budget, run) -> tuple[bool, bool]:
    """(stop, converged) after sweep ``k`` with best bounds ``hist``: the callback asks to stop,
    the bound meets ``upper``, it gained under ``tol`` (relative) over 5 sweeps, or the time
    budget is spent (``run.check_time`` raises at the run's own limit)."""
    best = hist[-1]
    if on_sweep is not None and on_sweep(phi, best, k):
        return True, False
    if upper is not None and best >= upper - 1e-9 * (1.0 + abs(upper)):
        return True, True
    if len(hist) > 5 and hist[-1] - hist[-6] <= tol * (1.0 + abs(hist[-1])):
        return True, True
    if time_budget is not None and time.perf_counter() - t0 >= time_budget:
        return True, False
    if run is not None:
        run.check_time()
    return False, False


def run_mplp(
    dp: DualProblem,
    run: Run | None = None,
    *,
    max_sweeps: int = 200,
    tol: float = 1e-7,
    upper: float | None = None,
    time_budget: float | None = None,
    on_sweep=None,
) -> tuple[np.ndarray, float, int, bool]:
    """Sweep (alternating forward and backward colour order) until the bound stops rising by
    more than ``tol`` (relative) over 5 sweeps, meets ``upper``, ``max_sweeps`` or the
    ``time_budget`` (seconds of ``run``'s clock). Returns ``(phi, bound, sweeps, converged)``.

    ``on_sweep(phi, bound, sweep)`` is called after every sweep (may return True to stop).
    """
    t0 = time.perf_counter()
    phi = _beliefs(dp)
    best = dual_bound(dp, phi)
    hist = [best]
    converged = False
    k = 0
    for k in range(1, max_sweeps + 1):
        _sweep(dp, phi, reverse=bool(k % 2 == 0))
        b = dual_bound(dp, phi)
        best = max(best, b)
        hist.append(best)
        stop, converged = _stop_sweeps(hist, phi, k, upper, tol, on_sweep, t0, time_budget, run)
        if stop:
            break
    return phi, best, k, converged


def reduced_costs(phi: np.ndarray) -> np.ndarray:
    """``phi - min phi`` per variable: a labeling with ``x_i = s`` has energy at least
    ``bound + reduced[i, s]`` (every other term is at least its minimum)."""
    return phi - phi.min(axis=1, keepdims=True)


def _valid(dp: DualProblem) -> np.ndarray:
    return np.arange(dp.K)[None, :] < np.asarray(dp.n_states)[:, None]


def decode(dp: DualProblem, phi: np.ndarray) -> np.ndarray:
    """Per-variable argmin of the beliefs (valid states only)."""
    return np.argmin(np.where(_valid(dp), phi, np.inf), axis=1).astype(np.int64)


@register
class MPLP(Solver):
    """MPLP message passing on factors of any arity: a certified lower bound and a labeling
    (belief decoding polished by ICM). Heuristic for the labeling; ``OPTIMAL`` only when the
    bound meets the energy.

    Parameters
    ----------
    max_sweeps : int
    tol : float
        Relative bound improvement over 5 sweeps below which it has converged.
    decode_every : int
        Decode (and polish by ICM) every this many sweeps.
    time_limit : float or None
    seed : int
        Colouring order of the factors and of ICM.
    """

    name = "mplp"
    exact = False

    def __init__(
        self,
        *,
        max_sweeps: int = 300,
        tol: float = 1e-7,
        decode_every: int = 10,
        time_limit: float | None = None,
        seed: int = 0,
    ) -> None:
        self.max_sweeps = max_sweeps
        self.tol = tol
        self.decode_every = decode_every
        self.time_limit = time_limit
        self.seed = seed

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        from .icm import _ICMEngine

        dp = dual_problem(graph, seed=self.seed)
        engine = _ICMEngine(graph, self.seed)
        state = {"x": None, "e": np.inf}
        every = max(1, int(self.decode_every))

        def polish(phi):
            x, _, _ = engine.run(decode(dp, phi), 20, run)
            e = float(graph.energy(x))
            if e < state["e"]:
                state["x"], state["e"] = x, e
            return e

        def on_sweep(phi, b, k):
            if k == 1 or k % every == 0:
                polish(phi)
                return run.report(state["x"], bound=b)
            return run.report(bound=b)

        x0 = graph.unary_argmin() if init is None else init
        e0 = float(graph.energy(x0))
        state["x"], state["e"] = x0, e0
        run.report(x0)
        phi, b, k, conv = run_mplp(dp, run, max_sweeps=self.max_sweeps, tol=self.tol,
                                   on_sweep=lambda p, bb, kk: on_sweep(p, bb, kk) or (
                                       np.isfinite(state["e"])
                                       and bb >= state["e"] - 1e-9 * (1 + abs(state["e"]))))
        polish(phi)
        run.report(state["x"], bound=b)
        e = state["e"]
        st = Status.OPTIMAL if np.isfinite(e) and b >= e - 1e-7 else Status.FEASIBLE
        stop = StopReason.CALLBACK if run.stopped else (
            StopReason.CONVERGED if conv or st == Status.OPTIMAL else StopReason.ITERATION_LIMIT)
        return Outcome(state["x"], status=st, bound=min(b, e) if st == Status.OPTIMAL else b,
                       info={"sweeps": k, "big": dp.big}, stop_reason=stop)


def label_bounds(dp: DualProblem, phi: np.ndarray, bound: float) -> np.ndarray:
    """``lb[i, s]``: a lower bound on the energy of every labeling with ``x_i = s``.

    ``bound + (phi_i(s) - min phi_i) + sum_{f ∋ i} (min_{x_f: x_i = s} psi_f - min psi_f)``:
    every term of the reparametrised energy is at least its minimum, and the terms touching
    ``x_i`` at least their minimum given ``x_i = s``.
    """
    lb = bound + reduced_costs(phi)
    for g, lam in zip(dp.groups, dp.lam, strict=True):
        if not len(g.scopes):
            continue
        a = g.scopes.shape[1]
        psi = _remainder(g, lam)
        mn = psi.reshape(len(psi), -1).min(axis=1)
        for j in range(a):
            axes = tuple(k + 1 for k in range(a) if k != j)
            np.add.at(lb, g.scopes[:, j], psi.min(axis=axes) - mn[:, None])
    return lb


class _SRMPPlan:
    """Per colour class of variables (no two in one factor), the factor rows touching it."""

    def __init__(self, dp: DualProblem, seed: int) -> None:
        n = dp.n
        pairs = []
        for g in dp.groups:
            a = g.scopes.shape[1]
            for p in range(a):
                for q in range(p + 1, a):
                    pairs.append(g.scopes[:, [p, q]])
        pairs = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
        self.classes = color_classes(n, pairs, seed) if n else []
        col = np.zeros(n, np.int64)
        for c, cls in enumerate(self.classes):
            col[cls] = c
        self.col = col
        C = len(self.classes)
        # rows[c][gi][j] = (rows, var, fwd_in, fwd_out): factors whose j-th variable is in class c
        self.rows = [[[None] * g.scopes.shape[1] for g in dp.groups] for _ in range(C)]
        n_lo = np.zeros(n, np.int64)  # factors with an earlier variable (forward order)
        n_hi = np.zeros(n, np.int64)
        for gi, g in enumerate(dp.groups):
            cs = col[g.scopes]
            lo, hi = cs.min(axis=1), cs.max(axis=1)
            a = g.scopes.shape[1]
            for j in range(a):
                cj = cs[:, j]
                o = np.argsort(cj, kind="stable")
                bnd = np.searchsorted(cj[o], np.arange(C + 1))
                np.add.at(n_lo, g.scopes[:, j], (lo < cj).astype(np.int64))
                np.add.at(n_hi, g.scopes[:, j], (hi > cj).astype(np.int64))
                for c in range(C):
                    r = o[bnd[c]:bnd[c + 1]]
                    if len(r):
                        self.rows[c][gi][j] = (r, g.scopes[r, j], lo[r] < c, hi[r] > c)
        self.omega = 1.0 / np.maximum(np.maximum(n_lo, n_hi), 1)


def run_srmp(
    dp: DualProblem,
    run: Run | None = None,
    *,
    max_sweeps: int = 200,
    tol: float = 1e-7,
    upper: float | None = None,
    time_budget: float | None = None,
    on_sweep=None,
    seed: int = 0,
) -> tuple[np.ndarray, float, int, bool]:
    """Sequential reweighted message passing (SRMP / TRW-S generalised to factors of any arity,
    Kolmogorov 2015) on the same messages and with the same certified bound as
    :func:`run_mplp` (same arguments and returns). Variables are visited colour class by colour
    class, forward then backward; at a variable, the factors holding an earlier variable send
    it their whole min-marginal, then a share ``1 / max(#earlier, #later)`` of its belief goes
    back to each factor holding a later variable.
    """
    t0 = time.perf_counter()
    plan = dp.__dict__.get("_plan")
    if plan is None:
        plan = dp.__dict__["_plan"] = _SRMPPlan(dp, seed)
    psi = [_remainder(g, lam) for g, lam in zip(dp.groups, dp.lam, strict=True)]
    phi = _beliefs(dp)
    best = dual_bound(dp, phi)
    hist = [best]
    converged = False
    C = len(plan.classes)
    k = 0
    for k in range(1, max_sweeps + 1):
        fwd = k % 2 == 1
        for c in (range(C) if fwd else range(C - 1, -1, -1)):
            for step in (0, 1):
                for gi, g in enumerate(dp.groups):
                    a = g.scopes.shape[1]
                    for j in range(a):
                        item = plan.rows[c][gi][j]
                        if item is None:
                            continue
                        r, var, early, late = item
                        into = early if fwd else late
                        outof = late if fwd else early
                        sel = into if step == 0 else outof
                        if not sel.any():
                            continue
                        rr, vv = r[sel], var[sel]
                        shape = [len(rr)] + [1] * a
                        shape[j + 1] = -1
                        if step == 0:
                            axes = tuple(q + 1 for q in range(a) if q != j)
                            d = psi[gi][rr].min(axis=axes)
                        else:
                            d = -(phi[vv] * plan.omega[vv][:, None])
                        dp.lam[gi][rr, j] += d
                        psi[gi][rr] -= d.reshape(shape)
                        np.add.at(phi, vv, d)
        phi = _beliefs(dp)  # no drift: beliefs and the bound from the messages themselves
        b = dual_bound(dp, phi)
        psi = [_remainder(g, lam) for g, lam in zip(dp.groups, dp.lam, strict=True)]
        best = max(best, b)
        hist.append(best)
        stop, converged = _stop_sweeps(hist, phi, k, upper, tol, on_sweep, t0, time_budget, run)
        if stop:
            break
    return phi, best, k, converged


def decode_sequential(dp: DualProblem, phi: np.ndarray, plan: _SRMPPlan | None = None,
                      seed: int = 0, order=None) -> np.ndarray:
    """TRW-S-style decoding: colour class by colour class (in ``order``, a permutation of the
    classes; default their own order), each variable takes the state minimising its belief
    plus, for every factor holding it, the factor remainder's minimum given the states already
    chosen (hard constraints are ``big`` there, so a compatible state is preferred when there
    is one)."""
    if plan is None:
        plan = dp.__dict__.get("_plan") or _SRMPPlan(dp, seed)
    n, K = dp.n, dp.K
    x = np.zeros(n, np.int64)
    done = np.zeros(n, bool)
    psi = [_remainder(g, lam) for g, lam in zip(dp.groups, dp.lam, strict=True)]
    st = np.arange(K)
    valid = _valid(dp)
    seq = range(len(plan.classes)) if order is None else [int(c) for c in order]
    for c in seq:
        cls = plan.classes[c]
        cost = phi[cls].copy()
        pos = np.full(n, -1, np.int64)
        pos[cls] = np.arange(len(cls))
        for gi, g in enumerate(dp.groups):
            a = g.scopes.shape[1]
            for j in range(a):
                item = plan.rows[c][gi][j]
                if item is None:
                    continue
                r, var, _, _ = item
                t = psi[gi][r].copy()
                for q in range(a):
                    if q == j:
                        continue
                    u = g.scopes[r, q]
                    pen = np.where(done[u][:, None] & (st[None, :] != x[u][:, None]), np.inf, 0.0)
                    shape = [len(r)] + [1] * a
                    shape[q + 1] = K
                    t = t + pen.reshape(shape)
                axes = tuple(q + 1 for q in range(a) if q != j)
                m = t.min(axis=axes)
                np.add.at(cost, pos[var], np.where(np.isfinite(m), m, dp.big))
        x[cls] = np.argmin(np.where(valid[cls], cost, np.inf), axis=1)
        done[cls] = True
    return x
