"""Exact branch and bound for dense binary selection components (keep / drop variables).

The components the pipeline's crowded images leave after roof duality can be nearly complete
graphs (~130 candidates, most pairs either a positive both-kept cost or an exclusion): far
too wide to eliminate, and CP-SAT's LP bound is weak on them (test image 00151: 7 s). Written as
``E(x) = c + sum_i a_i x_i + sum_{i<j} w_ij x_i x_j`` (exact for any binary pairwise energy;
an exclusion of ``(1, 1)`` is ``w_ij = +inf``), the search includes or drops the candidate of
least marginal cost given the kept ones. The bound on what the candidates ``C`` left can still
add, with ``g_j`` their marginal costs: any ``k`` of them lie in ``k`` distinct cliques of a
fixed partition of the exclusion graph, so they add at least the ``k`` smallest per-clique
minima of ``g`` plus the ``k (k - 1) / 2`` smallest pair costs within ``C``, minimised over
``k``. Duplicated detections of one chair form a clique, which is what makes the bound tight.

Work, not time, decides the result: at most ``node_limit`` nodes (then the best labeling
found and no proof); the caller's deadline is a safety net only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["selection_applies", "selection_bnb"]


def _multilinear(u, e, t, hv, hs):
    m = len(u)
    const = float(u[:, 0].sum())
    a = (u[:, 1] - u[:, 0]).astype(float)
    W = np.zeros((m, m))
    if len(e):
        t00, t01, t10, t11 = t[:, 0, 0], t[:, 0, 1], t[:, 1, 0], t[:, 1, 1]
        const += float(t00.sum())
        np.add.at(a, e[:, 0], t10 - t00)
        np.add.at(a, e[:, 1], t01 - t00)
        np.add.at(W, (e[:, 0], e[:, 1]), t11 - t10 - t01 + t00)
    W = W + W.T
    if len(hv):
        W[hv[:, 0], hv[:, 1]] = np.inf
        W[hv[:, 1], hv[:, 0]] = np.inf
    np.fill_diagonal(W, 0.0)
    return const, a, W


def selection_applies(u, e, t, hv, hs, *, max_size: int = 400, max_negative: float = 0.1,
                      min_density: float = 0.7) -> bool:
    """Whether a binary component suits :func:`selection_bnb`: at most ``max_size``
    variables, hard constraints only ``(1, 1)`` exclusions between two variables, at most a
    ``max_negative`` share of negative pair costs (attractive pairs weaken the bound), and at
    least a ``min_density`` share of all pairs linked (the pair term of the bound counts the
    smallest pair costs, so it is tight only where nearly every pair interacts; on sparser
    components CP-SAT's LP bound wins)."""
    m = len(u)
    if m < 2 or m > max_size:
        return False
    if len(hv) and (np.any(hv[:, 0] == hv[:, 1]) or np.any(hs != 1)):
        return False
    links = np.concatenate([np.asarray(e).reshape(-1, 2), np.asarray(hv).reshape(-1, 2)])
    if not len(links):
        return False
    links = np.sort(links, axis=1)
    linked = len(np.unique(links[:, 0] * m + links[:, 1]))
    if linked < min_density * m * (m - 1) / 2:
        return False
    if not len(e):
        return True
    w = t[:, 1, 1] - t[:, 1, 0] - t[:, 0, 1] + t[:, 0, 0]
    return float(np.mean(w < 0)) <= max_negative


def _cliques(ex: np.ndarray) -> np.ndarray:
    """Greedy partition of the exclusion graph into cliques (most excluded first)."""
    m = len(ex)
    cid = np.full(m, -1, np.int64)
    k = 0
    for i in np.argsort(-ex.sum(axis=1), kind="stable").tolist():
        if cid[i] >= 0:
            continue
        members = [i]
        for j in np.flatnonzero(ex[i] & (cid < 0)).tolist():
            if j != i and ex[j, members].all():
                members.append(j)
        cid[members] = k
        k += 1
    return cid


def selection_bnb(u, e, t, hv, hs, *, node_limit: int = 10_000, x0=None, out_of_time=None):
    """Exact minimum of a binary pairwise component (see the module docstring).

    Returns ``(labels int64 [m], value, proven, nodes)``: ``value`` the energy of ``labels``
    (the component's tables, constant included); ``proven`` False when the node limit or the
    deadline stopped the search.
    """
    m = len(u)
    const, a, W = _multilinear(u, e, t, hv, hs)
    cid = _cliques(np.isinf(W))
    has_neg = bool(np.any(W < 0))
    ncl = int(cid.max()) + 1 if m else 0
    S = np.zeros(m, bool)
    best_x = np.zeros(m, bool)
    best = 0.0  # keep nothing
    if x0 is not None:
        x0 = np.asarray(x0, bool)
        k = np.flatnonzero(x0)
        v0 = float(a[k].sum() + W[np.ix_(k, k)].sum() / 2.0)
        if np.isfinite(v0) and v0 < best:
            best, best_x = v0, x0.copy()
    state = {"best": best, "x": best_x, "nodes": 0, "stopped": False}

    def bound(g, C):
        mins = np.full(ncl, np.inf)
        np.minimum.at(mins, cid[C], g)
        gs = np.sort(mins[np.isfinite(mins)])
        Wcc = W[np.ix_(C, C)]
        if not (has_neg and np.any(Wcc < 0)):
            # no attractive pair: more items than negative minima never lower the bound
            gs = gs[gs < 0]
            if not len(gs):
                return 0.0
        k = np.arange(1, len(gs) + 1)
        npair = k * (k - 1) // 2
        need = int(npair[-1])
        if need:
            Wc = Wcc[np.triu_indices(len(C), 1)]
            need = min(need, len(Wc))
            ws = np.partition(Wc, need - 1)[:need] if need < len(Wc) else Wc
            cw = np.concatenate([[0.0], np.cumsum(np.sort(ws))])
            pair = cw[np.minimum(npair, need)]
            pair[npair > need] = np.inf  # fewer finite pairs than k items need: k impossible
        else:
            pair = np.zeros(len(gs))
        return min(0.0, float((np.cumsum(gs) + pair).min()))

    def rec(val, g, C):
        state["nodes"] += 1
        if val < state["best"] - 1e-12:
            state["best"], state["x"] = val, S.copy()
        if not len(C):
            return
        if state["nodes"] > node_limit or (out_of_time is not None and state["nodes"] % 256 == 0
                                           and out_of_time()):
            state["stopped"] = True
            return
        # the best is at most val (S itself), so a bound >= 0 prunes too
        if val + bound(g, C) >= state["best"] - 1e-12:
            return
        j = int(np.argmin(g))
        cj = int(C[j])
        keep = np.ones(len(C), bool)
        keep[j] = False
        wj = W[cj, C]
        inc = keep & np.isfinite(wj)
        S[cj] = True
        rec(val + float(g[j]), g[inc] + wj[inc], C[inc])
        S[cj] = False
        if not state["stopped"]:
            rec(val, g[keep], C[keep])

    import sys

    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 2 * m + 200))
    try:
        rec(0.0, a.copy(), np.arange(m))
    finally:
        sys.setrecursionlimit(old)
    x = state["x"].astype(np.int64)
    return x, const + state["best"], not state["stopped"], state["nodes"]
