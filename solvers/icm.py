"""Iterated conditional modes, vectorised over independent sets.

The variables are coloured (Jones-Plassmann on the interaction graph: pairwise edges,
higher-order scopes and hard constraints as cliques) so that no two variables of one colour
share a factor; a whole colour class is then updated at once, which is exactly sequential ICM
in colour order. Each variable moves to the state minimising (number of broken hard
constraints, energy) lexicographically, so a sweep never increases either the violation count
or, at equal violations, the energy. Ties keep the current state, so it terminates.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from factors import CompiledGraph

from .base import Outcome, Run, Solver, Status, StopReason, register
from .feasibility import RepairStatus, repair

__all__ = ["ICM", "color_classes"]


def _interaction_pairs(g: CompiledGraph) -> np.ndarray:
    # compact pairwise factors: the raw edges (same pairs, no dense view built)
    parts = [g.edges if g.has_compact else g.merged_pairwise[0]]
    hv, _ = g.hard_pairs
    parts.append(hv[hv[:, 0] != hv[:, 1]])
    cliques = [grp.scopes for grp in g.higher] + [s for s, _ in g.forbidden if s.shape[1] > 2]
    for scopes in cliques:
        a, b = np.triu_indices(scopes.shape[1], 1)
        parts.append(np.concatenate([scopes[:, [p, q]] for p, q in zip(a, b, strict=True)]))
    return np.concatenate([p.reshape(-1, 2) for p in parts]).astype(np.int64)


def color_classes(n: int, pairs: np.ndarray, seed: int = 0) -> list[np.ndarray]:
    """Independent sets covering ``0..n-1`` (Jones-Plassmann with seeded random priorities)."""
    rng = np.random.default_rng(seed)
    prio = rng.permutation(n).astype(np.int64)
    src = np.concatenate([pairs[:, 0], pairs[:, 1]])
    dst = np.concatenate([pairs[:, 1], pairs[:, 0]])
    colour = np.full(n, -1, np.int64)
    classes = []
    c = 0
    while (colour < 0).any():
        open_ = colour < 0
        live = open_[src] & open_[dst]
        nb = np.full(n, -1, np.int64)
        np.maximum.at(nb, src[live], prio[dst[live]])
        pick = open_ & (prio > nb)
        colour[pick] = c
        classes.append(np.flatnonzero(pick))
        c += 1
    return classes


@register
class ICM(Solver):
    """Iterated conditional modes (heuristic; a local minimum for single-variable moves).

    Parameters
    ----------
    start : str
        ``"best"`` (run from every start below and keep the best), ``"unary"`` (per-variable
        unary argmin), ``"zeros"``, ``"given"`` (the ``init`` passed to ``solve``; required)
        or ``"random"``.
    restarts : int
        Extra runs from seeded random labelings.
    max_iter : int
        Full sweeps per run.
    time_limit : float or None
    seed : int
        Colouring order and random starts.
    repair_time_limit : float
        Seconds for the CP-SAT feasibility repair when a run ends infeasible.
    """

    name = "icm"
    exact = False

    def __init__(
        self,
        *,
        start: str = "best",
        restarts: int = 0,
        max_iter: int = 100,
        time_limit: float | None = None,
        seed: int = 0,
        repair_time_limit: float = 10.0,
    ) -> None:
        self.start = start
        self.restarts = restarts
        self.max_iter = max_iter
        self.time_limit = time_limit
        self.seed = seed
        self.repair_time_limit = repair_time_limit

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        starts = {"best", "unary", "zeros", "given", "random"}
        if self.start not in starts:
            raise ValueError(f"icm: start must be one of {sorted(starts)}, got {self.start!r}")
        if self.start == "given" and init is None:
            raise ValueError("icm: start='given' needs init")
        rng = np.random.default_rng(self.seed)
        n = graph.n_variables
        inits = []
        if self.start in ("best", "unary"):
            inits.append(("unary", graph.unary_argmin()))
        if self.start in ("best", "zeros"):
            inits.append(("zeros", np.zeros(n, np.int64)))
        if init is not None and self.start in ("best", "given"):
            inits.append(("given", init.copy()))
        n_rand = self.restarts + (1 if self.start == "random" else 0)
        for _ in range(n_rand):
            inits.append(("random", (rng.random(n) * graph.n_states).astype(np.int64)))
        binary = (
            graph.max_states == 2
            and bool(np.all(graph.n_states == 2))
            and not any(len(grp) for grp in graph.higher)
            and all(sc.shape[1] <= 2 for sc, _ in graph.forbidden)
        )
        engine = _BinaryICMEngine(graph, self.seed) if binary else _ICMEngine(graph, self.seed)
        best, best_key, sweeps, stop = None, None, 0, StopReason.CONVERGED
        for tag, x0 in inits:
            x, it, conv = engine.run(x0, self.max_iter, run)
            sweeps += it
            key = (int(graph.violations(x)), float(graph.soft_energy(x)))
            if best_key is None or key < best_key:
                best, best_key, best_tag = x, key, tag
                run.report(energy=float(graph.energy(x)))
            if not conv:
                stop = StopReason.TIME_LIMIT if run.out_of_time() else StopReason.ITERATION_LIMIT
            if run.stopped:
                stop = StopReason.CALLBACK
            if run.out_of_time() or run.stopped:
                break
        info = {
            "sweeps": sweeps,
            "start": best_tag,
            "colors": len(engine.classes),
            "binary_fast_path": binary,
        }
        if best_key[0] > 0:
            left = run.time_left()
            rtl = self.repair_time_limit if left is None else min(self.repair_time_limit, left)
            if rtl <= 0:
                return Outcome(best, Status.UNKNOWN, info=info, stop_reason=StopReason.TIME_LIMIT)
            fixed, rs = repair(graph, best, time_limit=rtl, seed=self.seed)
            info["repaired"] = rs.value
            if rs == RepairStatus.INFEASIBLE:
                return Outcome(best, Status.INFEASIBLE, info=info, stop_reason=StopReason.COMPLETED)
            if rs == RepairStatus.UNKNOWN:
                return Outcome(best, Status.UNKNOWN, info=info, stop_reason=stop)
            best, _, _ = engine.run(fixed, self.max_iter, run)
        return Outcome(best, Status.FEASIBLE, info=info, stop_reason=stop)


class _ICMEngine:
    """Per-colour-class incidence plans for fast local-energy evaluation."""

    def __init__(self, g: CompiledGraph, seed: int) -> None:
        self.g = g
        n, K = g.n_variables, g.max_states
        self.classes = color_classes(n, _interaction_pairs(g), seed) if n else []
        col = np.zeros(n, np.int64)
        for c, cls in enumerate(self.classes):
            col[cls] = c
        # compact pairwise factors (Potts, truncated, sparse) are read through
        # CompiledGraph.pair_rows: O(K) per factor and no [E, K, K] tables
        self.compact = g.has_compact
        self.E, self.P = (g.edges, None) if self.compact else g.merged_pairwise
        hv, hs = g.hard_pairs
        self_conf = hv[:, 0] == hv[:, 1]
        self.forbid_state = np.zeros((n, K), np.int64)
        np.add.at(self.forbid_state, (hv[self_conf, 0], hs[self_conf, 0]), 1)
        self.hv, self.hs = hv[~self_conf], hs[~self_conf]
        self.base = np.where(g.state_mask, g.unary, np.inf)
        self.has_hard = g.has_hard
        big = [(sc, a) for sc, a in g.forbidden if sc.shape[1] > 2]
        E, hv = self.E, self.hv
        self.plans = []
        for c, cls in enumerate(self.classes):
            pos = np.full(n, -1, np.int64)
            pos[cls] = np.arange(len(cls))
            pa = np.flatnonzero(col[E[:, 0]] == c) if len(E) else np.zeros(0, np.int64)
            pb = np.flatnonzero(col[E[:, 1]] == c) if len(E) else np.zeros(0, np.int64)
            ha = np.flatnonzero(col[hv[:, 0]] == c)
            hb = np.flatnonzero(col[hv[:, 1]] == c)
            hi = [
                [np.flatnonzero(col[grp.scopes[:, k]] == c) for k in range(grp.arity)]
                for grp in g.higher
            ]
            fb = [[np.flatnonzero(col[sc[:, k]] == c) for k in range(sc.shape[1])] for sc, _ in big]
            self.plans.append((cls, pos, pa, pb, ha, hb, hi, fb))
        self.big = big
        if self.compact:
            self.compact_plans = [self._compact_plan(pl) for pl in self.plans]

    def _compact_plan(self, plan):
        """Per side (the class variable first / second on the edge): its position in the
        class, the other end, and the factors split into Potts (weights) and the rest."""
        g, E = self.g, self.E
        cls, pos, pa, pb = plan[:4]
        kind, gpos = g._row_kind
        potts = [gi for gi, grp in enumerate(g.compact) if grp.kind == "potts"]
        out = []
        for side, rows in ((0, pa), (1, pb)):
            isp = np.isin(kind[rows], potts)
            pr, rr = rows[isp], rows[~isp]
            w = np.zeros(len(pr))
            for gi in potts:
                m = kind[pr] == gi
                w[m] = g.compact[gi].weight[gpos[pr[m]]]
            out.append((side, pos[E[pr, side]], E[pr, 1 - side], w,
                        rr, pos[E[rr, side]], E[rr, 1 - side]))
        return out

    def _compact_pairs(self, x: np.ndarray, c: int, loc: np.ndarray) -> None:
        """Add the pairwise local energies of class ``c`` read from compact tables: Potts in
        O(1) per factor (``w`` on every state, ``-w`` on the neighbour's), the other kinds as
        O(K) rows (:meth:`factors.CompiledGraph.pair_rows`); sums by ``bincount``."""
        nc, K = loc.shape
        acc = np.zeros(nc * K)
        for side, pv, po, w, rr, rv, ro in self.compact_plans[c]:
            if len(pv):
                loc += np.bincount(pv, w, minlength=nc)[:, None]
                acc -= np.bincount(pv * K + x[po], w, minlength=nc * K)
            if len(rr):
                vals = self.g.pair_rows(rr, x[ro], side)
                idx = (rv[:, None] * K + np.arange(K)[None, :]).ravel()
                acc += np.bincount(idx, vals.ravel(), minlength=nc * K)
        loc += acc.reshape(nc, K)

    def local(self, x: np.ndarray, c: int):
        """Local energies and violation counts ``[len(class), K]`` for colour class ``c``."""
        g = self.g
        cls, pos, pa, pb, ha, hb, hi, fb = self.plans[c]
        loc = self.base[cls]  # fancy indexing copies
        E, P = self.E, self.P
        if self.compact:
            self._compact_pairs(x, c, loc)
        else:
            if len(pa):
                np.add.at(loc, pos[E[pa, 0]], P[pa, :, x[E[pa, 1]]])
            if len(pb):
                np.add.at(loc, pos[E[pb, 1]], P[pb, x[E[pb, 0]], :])
        for grp, sels in zip(g.higher, hi, strict=True):
            xs = x[grp.scopes]
            for p_, sel in enumerate(sels):
                if not len(sel):
                    continue
                idx = [sel[:, None]]
                for k in range(grp.arity):
                    idx.append(np.arange(g.max_states)[None, :] if k == p_ else xs[sel, k][:, None])
                np.add.at(loc, pos[grp.scopes[sel, p_]], grp.tables[tuple(idx)])
        if not self.has_hard:
            return loc, np.zeros(loc.shape, np.int64)
        viol = self.forbid_state[cls]
        hv, hs = self.hv, self.hs
        if len(ha):
            m = ha[x[hv[ha, 1]] == hs[ha, 1]]
            np.add.at(viol, (pos[hv[m, 0]], hs[m, 0]), 1)
        if len(hb):
            m = hb[x[hv[hb, 0]] == hs[hb, 0]]
            np.add.at(viol, (pos[hv[m, 1]], hs[m, 1]), 1)
        for (scopes, assign), sels in zip(self.big, fb, strict=True):
            match = x[scopes] == assign
            for p_, sel in enumerate(sels):
                if not len(sel):
                    continue
                others = np.delete(match[sel], p_, axis=1).all(axis=1)
                m = sel[others]
                np.add.at(viol, (pos[scopes[m, p_]], assign[m, p_]), 1)
        return loc, viol

    def run(self, x0: np.ndarray, max_iter: int, run: Run):
        x = np.array(x0, dtype=np.int64)
        if not len(x):
            return x, 0, True
        big = np.iinfo(np.int64).max
        for it in range(1, max_iter + 1):
            changed = 0
            for c, cls in enumerate(self.classes):
                lv, vv = self.local(x, c)
                vv = np.where(np.isfinite(lv), vv, big)
                minv = vv.min(axis=1, keepdims=True)
                bst = np.argmin(np.where(vv == minv, lv, np.inf), axis=1)
                cur = x[cls]
                r = np.arange(len(cls))
                vb, vc = vv[r, bst], vv[r, cur]
                better = (vb < vc) | ((vb == vc) & (lv[r, bst] < lv[r, cur] - 1e-12))
                if better.any():
                    x[cls[better]] = bst[better]
                    changed += int(better.sum())
            if run.report(energy=float(self.g.energy(x))) or run.out_of_time():
                return x, it, changed == 0
            if not changed:
                return x, it, True
        return x, max_iter, False


class _BinaryICMEngine:
    """All-binary pairwise graphs: flip gains as sparse products, one per colour class.

    With ``x`` in {0, 1}^n, the energy change of setting ``x_v = 1`` instead of 0 is
    ``d_v = a_v + (W x)_v`` and the change in broken hard constraints ``h_v + (H x)_v``; both
    are exact for pairwise terms, so a class update is the same move as in :class:`_ICMEngine`.
    """

    def __init__(self, g: CompiledGraph, seed: int) -> None:
        self.g = g
        n = g.n_variables
        self.classes = color_classes(n, _interaction_pairs(g), seed) if n else []
        E, P = g.merged_pairwise
        i, j = E[:, 0], E[:, 1]
        a = g.unary[:, 1] - g.unary[:, 0]
        a = a + np.bincount(i, P[:, 1, 0] - P[:, 0, 0], minlength=n)
        a = a + np.bincount(j, P[:, 0, 1] - P[:, 0, 0], minlength=n)
        w = P[:, 1, 1] - P[:, 1, 0] - P[:, 0, 1] + P[:, 0, 0]
        W = sp.csr_array(
            (np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n)
        )
        hv, hs = g.hard_pairs
        self.has_hard = len(hv) > 0
        h = np.zeros(n)
        rows, cols, vals = [], [], []
        selfc = hv[:, 0] == hv[:, 1]
        # a forbidden single state: +1 broken constraint for state 1, -1 (i.e. +1 at 0) for 0
        np.add.at(h, hv[selfc, 0], np.where(hs[selfc, 0] == 1, 1.0, -1.0))
        for side in (0, 1):
            u, o = hv[~selfc, side], hv[~selfc, 1 - side]
            su, so = hs[~selfc, side], hs[~selfc, 1 - side]
            sign = np.where(su == 1, 1.0, -1.0)  # conflict on u=1 raises, on u=0 lowers d
            # [x_o == so] = x_o (so = 1) or 1 - x_o (so = 0)
            np.add.at(h, u, np.where(so == 1, 0.0, sign))
            rows.append(u)
            cols.append(o)
            vals.append(np.where(so == 1, sign, -sign))
        H = (
            sp.csr_array(
                (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
            )
            if rows and len(np.concatenate(rows))
            else sp.csr_array((n, n))
        )
        self.a, self.h = a, h
        self.W = [W[cls] for cls in self.classes]
        self.H = [H[cls] for cls in self.classes]

    def run(self, x0: np.ndarray, max_iter: int, run: Run):
        x = np.array(x0, dtype=np.int64)
        if not len(x):
            return x, 0, True
        xf = x.astype(np.float64)
        for it in range(1, max_iter + 1):
            changed = 0
            for c, cls in enumerate(self.classes):
                d = self.a[cls] + self.W[c] @ xf
                cur = x[cls]
                if self.has_hard:
                    dv = np.rint(self.h[cls] + self.H[c] @ xf)
                    # flip when it breaks fewer constraints, or as many and lowers the energy
                    gain_v = np.where(cur == 0, -dv, dv)
                    gain_e = np.where(cur == 0, -d, d)
                    flip = (gain_v > 0) | ((gain_v == 0) & (gain_e > 1e-12))
                else:
                    flip = np.where(cur == 0, d < -1e-12, d > 1e-12)
                if flip.any():
                    idx = cls[flip]
                    x[idx] = 1 - x[idx]
                    xf[idx] = x[idx]
                    changed += int(flip.sum())
            if run.report(energy=float(self.g.energy(x))) or run.out_of_time():
                return x, it, changed == 0
            if not changed:
                return x, it, True
        return x, max_iter, False
