"""Domain reduction: the graph restricted to the states still alive, with fixed variables
conditioned out.

:func:`restrict` takes a boolean ``alive [n, K]`` (at least one state per variable) and
returns a :class:`Restricted` problem: the variables with one alive state are fixed and their
factors conditioned (a triple with one fixed variable becomes a pair, and so on), the others
keep only their alive states (renumbered ``0..K'-1``; padding states forbidden). The residual
graph's energy plus ``constant`` is the original energy of the lifted labeling, so minimising it
minimises the original over the alive states. Used by ``hybrid`` after label pruning by the
dual's per-label bounds (a state whose bound exceeds a known energy is in no better labeling).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from factors import CompiledGraph, FactorGraph

__all__ = ["Restricted", "restrict"]


@dataclass(frozen=True)
class Restricted:
    """A restricted problem. ``graph`` is over the ``free`` variables (in order); ``dom[f, t]``
    is the original state of residual state ``t`` of free variable ``f``; ``fixed`` the
    original labeling of the fixed variables (entries of free ones are placeholders);
    ``infeasible`` when the fixed states alone break a hard constraint."""

    graph: FactorGraph
    free: np.ndarray
    dom: np.ndarray
    inv: np.ndarray
    fixed: np.ndarray
    constant: float
    infeasible: bool

    def lift(self, y: np.ndarray) -> np.ndarray:
        """The original labeling of a residual labeling ``y``."""
        x = self.fixed.copy()
        if len(self.free):
            x[self.free] = self.dom[np.arange(len(self.free)), np.asarray(y, dtype=np.int64)]
        return x

    def project(self, x: np.ndarray) -> np.ndarray | None:
        """The residual labeling of ``x`` (None if ``x`` uses a pruned state or differs from
        a fixed one)."""
        x = np.asarray(x, dtype=np.int64)
        fx = np.ones(len(x), bool)
        fx[self.free] = False
        if np.any(x[fx] != self.fixed[fx]):
            return None
        y = self.inv[self.free, x[self.free]] if len(self.free) else np.zeros(0, np.int64)
        return None if np.any(y < 0) else y.astype(np.int64)


def restrict(graph: CompiledGraph, alive: np.ndarray) -> Restricted:
    """The problem over the alive states (see the module docstring)."""
    n, K = graph.n_variables, max(graph.max_states, 1)
    alive = np.asarray(alive, dtype=bool).reshape(n, K) & graph.state_mask
    cnt = alive.sum(axis=1)
    if np.any(cnt == 0):
        raise ValueError("restrict: a variable has no alive state")
    free = np.flatnonzero(cnt > 1)
    nf = len(free)
    Kp = int(cnt[free].max()) if nf else 1
    fixed = np.argmax(alive, axis=1).astype(np.int64)  # the state of a fixed variable
    pos = np.full(n, -1, np.int64)
    pos[free] = np.arange(nf)
    dom = np.zeros((nf, Kp), np.int64)
    inv = np.full((n, K), -1, np.int64)
    if nf:
        order = np.argsort(~alive[free], axis=1, kind="stable")[:, :Kp]  # alive states first
        dom = order.astype(np.int64)
        valid = np.arange(Kp)[None, :] < cnt[free][:, None]
        dom = np.where(valid, dom, dom[:, :1])
        rr, tt = np.nonzero(valid)
        inv[free[rr], dom[rr, tt]] = tt
    is_fixed = pos < 0
    const = float(graph.constant)
    fx = np.flatnonzero(is_fixed)
    const += float(graph.unary[fx, fixed[fx]].sum())
    g = FactorGraph()
    v = g.add_variables(nf, Kp) if nf else np.zeros(0, np.int64)
    unary = graph.unary[free[:, None], dom] if nf else np.zeros((0, Kp))
    unary = np.array(unary, dtype=float)
    # soft tables of every arity: pairwise first, then the higher groups
    groups = [(np.asarray(graph.edges).reshape(-1, 2), np.asarray(graph.pairwise))]
    groups += [(np.asarray(h.scopes), np.asarray(h.tables)) for h in graph.higher if len(h)]
    for scopes, tables in groups:
        if not len(scopes):
            continue
        a = scopes.shape[1]
        fm = ~is_fixed[scopes]
        code = (fm * (1 << np.arange(a))[None, :]).sum(axis=1)
        for c in np.unique(code):
            rows = np.flatnonzero(code == c)
            fpos = [q for q in range(a) if (int(c) >> q) & 1]
            k = len(fpos)
            R = len(rows)
            idx = [rows.reshape((R,) + (1,) * k)]
            for q in range(a):
                var = scopes[rows, q]
                if q in fpos:
                    m = fpos.index(q)
                    shape = [R] + [1] * k
                    shape[m + 1] = Kp
                    idx.append(dom[pos[var]].reshape(shape))
                else:
                    idx.append(fixed[var].reshape((R,) + (1,) * k))
            vals = tables[tuple(idx)]
            if k == 0:
                const += float(vals.sum())
            elif k == 1:
                np.add.at(unary, pos[scopes[rows, fpos[0]]], vals)
            else:
                sc = pos[scopes[rows][:, fpos]]
                if k == 2:
                    g.add_pairwise(sc, vals)
                else:
                    g.add_factors(sc, vals)
    if nf:
        g.add_unaries(v, unary)
    # hard constraints: (vars [M, a], states [M, a]) rows of each arity
    hard = []
    hv, hs = graph.hard_pairs
    single = hv[:, 0] == hv[:, 1]
    hard.append((hv[single, :1], hs[single, :1]))
    hard.append((hv[~single], hs[~single]))
    hard += [(np.asarray(s), np.asarray(a)) for s, a in graph.forbidden if s.shape[1] > 2]
    infeasible = False
    for hvars, hst in hard:
        if not len(hvars):
            continue
        a = hvars.shape[1]
        isfix = is_fixed[hvars]
        # a fixed position not at the forbidden state: the constraint cannot bite
        active = np.all(~isfix | (fixed[hvars] == hst), axis=1)
        # a free position at a pruned state: cannot bite either
        t = inv[hvars, hst]
        active &= np.all(isfix | (t >= 0), axis=1)
        nfree = (~isfix).sum(axis=1)
        if np.any(active & (nfree == 0)):
            infeasible = True
        for k in range(1, a + 1):
            rows = np.flatnonzero(active & (nfree == k))
            if not len(rows):
                continue
            m = ~isfix[rows]
            sc = pos[hvars[rows]][m].reshape(len(rows), k)
            st = t[rows][m].reshape(len(rows), k)
            g.add_forbidden_batch(sc, st)
    if nf:
        rr, tt = np.nonzero(np.arange(Kp)[None, :] >= cnt[free][:, None])
        if len(rr):
            g.add_forbidden_batch(rr[:, None], tt[:, None])
    return Restricted(g, free, dom, inv, fixed, const, bool(infeasible))
