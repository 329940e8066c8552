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


@dataclass
class LowDegree:
    """What :func:`eliminate_low_degree` leaves: ``graph`` over the ``kept`` variables (in
    order), ``constant`` (the minimum of what was eliminated away entirely, ``inf`` when
    that part is infeasible) and the eliminations for :meth:`lift`."""

    graph: FactorGraph
    kept: np.ndarray
    constant: float
    steps: list
    n: int

    def lift(self, y: np.ndarray) -> np.ndarray:
        """The original labeling: the kept variables from ``y``, the eliminated ones by
        back-substitution (their argmin given their neighbours), in reverse order."""
        x = np.zeros(self.n, np.int64)
        x[self.kept] = np.asarray(y, dtype=np.int64)
        for v, rest, am in reversed(self.steps):
            x[v] = int(am[tuple(int(x[u]) for u in rest)]) if rest else int(am)
        return x


def _expand(table: np.ndarray, scope: tuple, union: tuple, sizes: dict) -> np.ndarray:
    """``table`` over ``scope`` broadcast to the axes of ``union``."""
    perm = sorted(range(len(scope)), key=lambda i: union.index(scope[i]))
    t = np.transpose(table, perm)
    shape = [sizes[u] if u in scope else 1 for u in union]
    return t.reshape(shape)


def eliminate_low_degree(graph: CompiledGraph, max_degree: int = 2) -> LowDegree:
    """Bucket-eliminate, one after another, the variables with at most ``max_degree``
    neighbours (sharing a factor or a hard constraint), updating the neighbours' degrees as
    they go: leaves and chains of a pedigree, trees hanging off a core. Exact: the remaining
    graph's minimum plus ``constant`` is the original minimum, and :meth:`LowDegree.lift`
    completes its labeling optimally. Hard constraints are ``inf`` entries; a remaining table
    with ``inf`` entries becomes a soft table plus forbidden assignments.
    """
    import heapq

    from .elimination import graph_tables

    n = graph.n_variables
    ns = {v: int(k) for v, k in enumerate(graph.n_states.tolist())}
    tabs: dict[tuple, np.ndarray] = {}
    for sc, t in graph_tables(graph):
        sc = tuple(int(u) for u in sc)
        if sc in tabs:
            tabs[sc] = tabs[sc] + t
        else:
            tabs[sc] = np.array(t, dtype=float)
    by_var: list[set] = [set() for _ in range(n)]
    for sc in tabs:
        for u in sc:
            by_var[u].add(sc)

    def nbrs(v):
        return {u for sc in by_var[v] for u in sc if u != v}

    heap = [(len(nbrs(v)), v) for v in range(n)]
    heapq.heapify(heap)
    gone = np.zeros(n, bool)
    steps = []
    const = float(graph.constant)
    while heap:
        d, v = heapq.heappop(heap)
        if gone[v]:
            continue
        nb = nbrs(v)
        if len(nb) != d:
            heapq.heappush(heap, (len(nb), v))
            continue
        if d > max_degree:
            break
        rest = tuple(sorted(nb))
        union = (v,) + rest
        total = np.zeros([ns[u] for u in union])
        for sc in list(by_var[v]):
            total = total + _expand(tabs.pop(sc), sc, union, ns)
            for u in sc:
                by_var[u].discard(sc)
        with np.errstate(invalid="ignore"):
            mn = total.min(axis=0)
        am = total.argmin(axis=0)
        steps.append((v, rest, am))
        gone[v] = True
        if rest:
            if rest in tabs:
                tabs[rest] = tabs[rest] + mn
            else:
                tabs[rest] = mn
                for u in rest:
                    by_var[u].add(rest)
            for u in rest:
                heapq.heappush(heap, (len(nbrs(u)), u))
        else:
            const += float(mn)
    kept = np.flatnonzero(~gone)
    pos = np.full(n, -1, np.int64)
    pos[kept] = np.arange(len(kept))
    g = FactorGraph()
    if len(kept):
        g.add_variables(len(kept), [ns[int(u)] for u in kept])
    for sc, t in tabs.items():
        bad = ~np.isfinite(t)
        soft = np.where(bad, 0.0, t)
        s2 = [int(pos[u]) for u in sc]
        if len(sc) == 1:
            g.add_unary(s2[0], soft)
        elif len(sc) == 2:
            g.add_pairwise([s2], soft[None])
        else:
            g.add_factor(s2, soft)
        if bad.any():
            g.add_forbidden(s2, np.argwhere(bad))
    return LowDegree(g, kept, const, steps, n)


def absorb_pairwise(graph: CompiledGraph) -> FactorGraph | None:
    """The same energy with every pairwise table added into a higher-order table holding both
    its variables (fewer factors and marginalisation rows for an LP: HiGHS proves the
    surface-labelling instances about twice as fast). Hard constraints are copied as they are.
    None when there is nothing to absorb or the variables' state counts differ."""
    from .mplp import _absorb, _merge

    K = int(graph.max_states)
    if not graph.n_variables or not np.all(graph.n_states == K) or not any(len(h) for h in graph.higher):
        return None
    if not len(graph.edges):
        return None
    merged = {}
    z = np.zeros((0, 2), np.int64)
    merged[2] = _merge(np.asarray(graph.edges), np.asarray(graph.pairwise), z, z, K)
    for h in graph.higher:
        if len(h):
            za = np.zeros((0, h.arity), np.int64)
            merged[h.arity] = _merge(np.asarray(h.scopes), np.asarray(h.tables), za, za, K)
    _absorb(merged, K)
    g = FactorGraph()
    v = g.add_variables(graph.n_variables, K)
    g.add_unaries(v, graph.unary)
    g.add_constant(float(graph.constant))
    for a, m in sorted(merged.items()):
        if m is None:
            continue
        sc, tab, _ = m
        if a == 2:
            g.add_pairwise(sc, tab)
        else:
            g.add_factors(sc, tab)
    for sc, asg in graph.forbidden:
        if len(sc):
            g.add_forbidden_batch(sc, asg)
    if len(graph.excl_vars):
        g.add_exclusions(graph.excl_vars, graph.excl_states)
    for gi in range(len(graph.amo_ptr) - 1):
        lo, hi = graph.amo_ptr[gi], graph.amo_ptr[gi + 1]
        g.add_at_most_one(graph.amo_vars[lo:hi].tolist(), graph.amo_states[lo:hi].tolist())
    return g
