"""Array-level roof duality (QPBO) for binary pairwise energies.

Energy: ``E(x) = sum_i U[i, x_i] + sum_e T[e, x_a, x_b]`` with ``edges[e] = (a, b)``, binary
``x``. Roof duality on the doubled ("implication") graph: node ``p`` carries ``x_p`` and node
``p + n`` carries ``1 - x_p``; each term is split half on each copy, so every symmetric cut costs
exactly ``E(x) - const`` (capacities are doubled to stay integral) and a minimum cut gives the
roof-dual lower bound. Persistencies come from the residual graph of one maximum flow made
symmetric (the average of the flow and its mirror):

* *strong*: nodes reachable from the source (or reaching the sink): every optimum agrees;
* *weak*: the strongly connected components of the rest, labelled in reverse topological order
  (Kolmogorov & Rother 2007): together with the strong ones an autarky, i.e. replacing any
  labelling's values on this set never raises its energy, so some optimum agrees.

Integer capacities come from quantising the energy at ``scale`` units per energy unit; every
result is exact for the quantised energy, and the bound is corrected by the quantisation error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .maxflow import INT32_CAPACITY_LIMIT, max_flow, reachable

__all__ = [
    "RoofDual",
    "roof_dual",
    "choose_scale",
    "condition",
    "condition_hard",
    "binary_energy",
    "components",
]


@dataclass(frozen=True)
class RoofDual:
    """Result of :func:`roof_dual`.

    Attributes
    ----------
    labels : ndarray of int8, shape (n,)
        0 / 1 where persistent, -1 where unlabelled.
    strong : ndarray of bool, shape (n,)
        True where the label is strongly persistent (every optimum agrees).
    bound : float
        Roof-dual lower bound on the (unquantised) energy, quantisation error subtracted.
    quant_error : float
        Largest possible difference between the quantised and the true energy of a labelling.
    scale : float
        Quantisation scale used (integer units per energy unit).
    """

    labels: np.ndarray
    strong: np.ndarray
    bound: float
    quant_error: float
    scale: float


def binary_energy(
    unary: np.ndarray, edges: np.ndarray, tables: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """Energy of one labelling ``x[n]`` or a batch ``x[B, n]`` (vectorised)."""
    x = np.asarray(x, dtype=np.intp)
    if x.ndim == 1:
        return float(
            unary[np.arange(len(x)), x].sum()
            + tables[np.arange(len(edges)), x[edges[:, 0]], x[edges[:, 1]]].sum()
        )
    rows = np.arange(unary.shape[0])
    e = np.arange(len(edges))
    return unary[rows, x].sum(axis=1) + tables[e, x[:, edges[:, 0]], x[:, edges[:, 1]]].sum(axis=1)


def choose_scale(unary: np.ndarray, tables: np.ndarray, resolution: float | None = None) -> float:
    """Quantisation scale: as fine as the 32-bit flow allows, or ``1 / resolution`` if given.

    The doubled graph's total capacity is bounded by twice the sum of absolute table entries
    (times a small factor for the reparameterisation); the scale keeps it below 2**30.
    """
    # the largest entry factored out first, so huge energies (1e300) do not overflow to inf
    top = float(max(np.abs(unary).max(initial=0.0), np.abs(tables).max(initial=0.0)))
    if top == 0.0:
        return 1.0
    rel = float(np.abs(unary / top).sum() + 4.0 * np.abs(tables / top).sum())
    auto = ((2**30) / 4.0 / top) / rel
    if resolution is not None:
        if not resolution > 0:
            raise ValueError(f"resolution must be positive, got {resolution}")
        if 1.0 / resolution > auto:
            raise ValueError(
                f"resolution {resolution} too fine for 32-bit max-flow on this energy "
                f"(finest allowed {1.0 / auto:.3g})"
            )
        return 1.0 / resolution
    return auto


def _build(uq: np.ndarray, edges: np.ndarray, tq: np.ndarray):
    """Arcs of the doubled graph from integer-quantised unary and pair tables."""
    n = uq.shape[0]
    a, b = edges[:, 0], edges[:, 1]
    A, B, C, D = tq[:, 0, 0], tq[:, 0, 1], tq[:, 1, 0], tq[:, 1, 1]
    w = B + C - A - D
    sub = w >= 0
    wneg = np.minimum(w, 0)
    const = int(uq[:, 0].sum()) + int((A + wneg).sum())
    d = uq[:, 1] - uq[:, 0]
    d = d + np.bincount(a, weights=C - A - wneg, minlength=n).astype(np.int64)
    d = d + np.bincount(b, weights=D - C, minlength=n).astype(np.int64)
    neg = d < 0
    const += int(d[neg].sum())
    s, t = 2 * n, 2 * n + 1
    idx = np.arange(n)
    cpos = np.where(neg, 0, d)
    cneg = np.where(neg, -d, 0)
    aw = np.abs(w)
    bbar = np.where(sub, b, b + n)  # head of the arc leaving a
    abar = a + n
    # mirrored arcs: (u -> v) and (mirror v -> mirror u)
    tails = np.concatenate([np.full(n, s), idx + n, idx, np.full(n, s), a, np.where(sub, b + n, b)])
    heads = np.concatenate([idx, np.full(n, t), np.full(n, t), idx + n, bbar, abar])
    caps = np.concatenate([cpos, cpos, cneg, cneg, aw, aw]).astype(np.int64)
    return tails, heads, caps, const


def _hard_arcs(hv: np.ndarray, hs: np.ndarray, n: int):
    """Arcs (with mirrors) for the terms ``[x_a == sa][x_b == sb]``.

    Cut arc u -> v costs when u is on the source side (label 0) and v on the sink side: the
    node "x_a == sa is true on the sink side" is ``a`` for sa = 1 and ``a + n`` for sa = 0.
    """
    a, b, sa, sb = hv[:, 0], hv[:, 1], hs[:, 0], hs[:, 1]
    pair = a != b
    u = np.where(sa == 1, a + n, a)[pair]  # source side  <=>  x_a == sa
    v = np.where(sb == 1, b, b + n)[pair]  # sink side    <=>  x_b == sb
    single = ~pair
    # forbidden x_a == sa: s -> (node whose sink side means x_a == sa), mirror to t
    w = np.where(sa == 1, a, a + n)[single]
    tails = np.concatenate([u, _mirror(v, n), np.full(len(w), 2 * n), _mirror(w, n)])
    heads = np.concatenate([v, _mirror(u, n), w, np.full(len(w), 2 * n + 1)])
    return tails, heads


def _mirror(nodes: np.ndarray, n: int) -> np.ndarray:
    out = np.where(nodes < n, nodes + n, nodes - n)
    out = np.where(nodes == 2 * n, 2 * n + 1, out)
    return np.where(nodes == 2 * n + 1, 2 * n, out)


def roof_dual(
    unary: np.ndarray,
    edges: np.ndarray,
    tables: np.ndarray,
    *,
    hard: tuple[np.ndarray, np.ndarray] | None = None,
    scale: float | None = None,
    weak: bool = True,
    rescale: bool = True,
) -> RoofDual:
    """Roof duality (basic QPBO) on arrays.

    Parameters
    ----------
    unary : ndarray, shape (n, 2)
        Unary energies.
    edges : ndarray of int, shape (E, 2)
        Pairs of distinct variables.
    tables : ndarray, shape (E, 2, 2)
        ``tables[e, x_a, x_b]``.
    scale : float, optional
        Quantisation scale; default from :func:`choose_scale`.
    hard : (vars [M, 2], states [M, 2]), optional
        Forbidden literal pairs: not both ``x[vars[m, 0]] == states[m, 0]`` and
        ``x[vars[m, 1]] == states[m, 1]`` (equal variables: a forbidden single state). They
        become arcs of "infinite" capacity (above any finite cut), which roof duality handles
        exactly; if every labelling breaks one, ``bound`` is ``inf``.
    weak : bool
        Also label the weakly persistent variables (strongly connected components).
    rescale : bool
        When the capacities at ``scale`` (finite arcs plus the "infinite" ones leaving the
        source) would pass the 32-bit limit, lower the scale until they fit (the returned
        ``scale`` and ``quant_error`` say which was used) instead of raising ``ValueError``.

    Returns
    -------
    RoofDual
    """
    unary = np.asarray(unary, dtype=float)
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    tables = np.asarray(tables, dtype=float).reshape(-1, 2, 2)
    n = unary.shape[0]
    if scale is None:
        scale = choose_scale(unary, tables)
    hard_arcs = None
    if hard is not None and len(hard[0]) and n:
        ht, hh = _hard_arcs(np.asarray(hard[0], np.intp), np.asarray(hard[1], np.intp), n)
        # duplicate constraints give parallel infinite arcs: one of each is enough
        key = np.unique(ht.astype(np.int64) * (2 * n + 2) + hh)
        hard_arcs = (key // (2 * n + 2), key % (2 * n + 2))
    n_src = 0 if hard_arcs is None else int(np.sum(hard_arcs[0] == 2 * n))
    while True:
        out = _roof_dual_at(unary, edges, tables, hard_arcs, n_src, scale, weak)
        if out is not None:
            return out
        if not rescale:
            raise ValueError("energy too large for 32-bit max-flow at this scale; lower the scale")
        scale = scale / 4.0


def _roof_dual_at(unary, edges, tables, hard_arcs, n_src, scale, weak):
    """Roof duality at one scale; None when the capacities do not fit 32 bits."""
    n = unary.shape[0]
    uq_f = unary * scale
    tq_f = tables * scale
    uq = np.rint(uq_f).astype(np.int64)
    tq = np.rint(tq_f).astype(np.int64)
    quant = (
        float(
            np.abs(uq_f - uq).max(axis=1).sum()
            + (np.abs(tq_f - tq).reshape(-1, 4).max(axis=1).sum() if len(tq) else 0.0)
        )
        / scale
    )
    labels = np.full(n, -1, dtype=np.int8)
    strong = np.zeros(n, dtype=bool)
    if n == 0:
        return RoofDual(labels, strong, 0.0, 0.0, scale)
    tails, heads, caps, const = _build(uq, edges, tq)
    finite = int(caps.sum())
    # the flow out of the source is at most the finite arcs plus one "infinite" arc
    # (finite + 1) per distinct infinite source arc: all of it must fit 32 bits
    if finite >= 2**30 or (n_src + 1) * (finite + 1) >= INT32_CAPACITY_LIMIT:
        return None
    s, t = 2 * n, 2 * n + 1
    inf_cap = finite + 1
    if hard_arcs is not None:
        ht, hh = hard_arcs
        tails = np.concatenate([tails, ht])
        heads = np.concatenate([heads, hh])
        caps = np.concatenate([caps, np.full(len(ht), inf_cap, dtype=np.int64)])
    flow = max_flow(2 * n + 2, tails, heads, caps, s, t)
    if flow.value >= inf_cap:
        return RoofDual(labels, strong, float("inf"), quant, float(scale))
    bound = (const + flow.value / 2.0) / scale - quant
    # symmetric residual: R(u, v) + R(mirror v, mirror u) > 0
    r = flow.residual.tocoo()
    rows = np.concatenate([r.row, _mirror(r.col, n)])
    cols = np.concatenate([r.col, _mirror(r.row, n)])
    g = sp.csr_array(
        (np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(2 * n + 2, 2 * n + 2)
    )
    from_s = reachable(g, s)
    zero = from_s[:n]
    one = from_s[n : 2 * n]
    labels[zero] = 0
    labels[one] = 1
    strong = zero | one
    if weak:
        rest = np.flatnonzero(~strong)
        if len(rest):
            _, comp = connected_components(g, directed=True, connection="strong")
            cp, cq = comp[rest], comp[rest + n]
            # scipy numbers strong components in reverse topological order (sinks first);
            # verified on the arcs below, else fall back to an explicit topological order.
            if not _reverse_topological(g, comp):
                comp = _topo_rank(g, comp)
                cp, cq = comp[rest], comp[rest + n]
            labels[rest[cp < cq]] = 0
            labels[rest[cp > cq]] = 1
    return RoofDual(labels, strong, float(bound), quant, float(scale))


def _reverse_topological(g: sp.csr_array, comp: np.ndarray) -> bool:
    c = g.tocoo()
    cu, cv = comp[c.row], comp[c.col]
    cross = cu != cv
    return bool(np.all(cu[cross] > cv[cross]))


def _topo_rank(g: sp.csr_array, comp: np.ndarray) -> np.ndarray:
    """Rank components so that every arc goes from a higher to a lower rank (Kahn, by levels)."""
    c = g.tocoo()
    cu, cv = comp[c.row], comp[c.col]
    cross = cu != cv
    k = int(comp.max()) + 1
    dag = sp.csr_array((np.ones(int(cross.sum())), (cu[cross], cv[cross])), shape=(k, k))
    dag.sum_duplicates()
    indeg = np.bincount(dag.indices, minlength=k)  # arcs into each component
    rank = np.empty(k, dtype=np.int64)
    alive = np.ones(k, dtype=bool)
    level = np.flatnonzero(indeg == 0)
    pos = k
    while len(level):
        rank[level] = np.arange(pos - len(level), pos)[::-1]
        pos -= len(level)
        alive[level] = False
        sub = dag[level]
        dec = np.bincount(sub.indices, minlength=k)
        indeg = indeg - dec
        level = np.flatnonzero(alive & (indeg == 0) & (dec > 0))
    return rank[comp]


def condition(
    unary: np.ndarray,
    edges: np.ndarray,
    tables: np.ndarray,
    fixed: np.ndarray,
    values: np.ndarray,
):
    """Fix the variables where ``fixed`` to ``values`` and return the residual problem.

    Parameters
    ----------
    unary, edges, tables : arrays
        The binary (or K-state, ``unary[n, K]``, ``tables[E, K, K]``) energy.
    fixed : ndarray of bool, shape (n,)
    values : ndarray of int, shape (n,)
        Labels used where ``fixed``.

    Returns
    -------
    sub_unary, sub_edges, sub_tables, const, free_index
        ``free_index`` maps residual variables to the original ones; ``const`` is the energy of
        the terms that involve only fixed variables.
    """
    n = unary.shape[0]
    free = ~fixed
    free_index = np.flatnonzero(free)
    remap = np.full(n, -1, dtype=np.intp)
    remap[free_index] = np.arange(len(free_index))
    a, b = edges[:, 0], edges[:, 1]
    fa, fb = fixed[a], fixed[b]
    both = fa & fb
    const = float(unary[fixed, values[fixed]].sum())
    if both.any():
        const += float(tables[both, values[a[both]], values[b[both]]].sum())
    u = unary.copy()
    ia = np.flatnonzero(fb & ~fa)  # b fixed: add row tables[e, :, x_b] to a
    if len(ia):
        np.add.at(u, a[ia], tables[ia, :, values[b[ia]]])
    ib = np.flatnonzero(fa & ~fb)
    if len(ib):
        np.add.at(u, b[ib], tables[ib, values[a[ib]], :])
    keep = ~fa & ~fb
    sub_edges = np.stack([remap[a[keep]], remap[b[keep]]], axis=1)
    return u[free_index], sub_edges, tables[keep], const, free_index


def condition_hard(
    hard: tuple[np.ndarray, np.ndarray], fixed: np.ndarray, values: np.ndarray
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Condition forbidden literal pairs on fixed variables (see :func:`condition`).

    Returns ``(vars, states, broken)`` over the free variables (renumbered), where ``broken``
    says a constraint among fixed variables alone is already violated.
    """
    hv, hs = (np.asarray(h, dtype=np.intp).reshape(-1, 2) for h in hard)
    n = len(fixed)
    remap = np.full(n, -1, dtype=np.intp)
    free_index = np.flatnonzero(~fixed)
    remap[free_index] = np.arange(len(free_index))
    fa, fb = fixed[hv[:, 0]], fixed[hv[:, 1]]
    ta = fa & (values[hv[:, 0]] == hs[:, 0])  # literal a fixed true
    tb = fb & (values[hv[:, 1]] == hs[:, 1])
    broken = bool(np.any(ta & tb))
    keep_pair = ~fa & ~fb
    a_only = ta & ~fb  # b's literal becomes forbidden
    b_only = tb & ~fa
    vars_ = np.concatenate(
        [
            hv[keep_pair],
            np.repeat(hv[a_only, 1:2], 2, axis=1),
            np.repeat(hv[b_only, 0:1], 2, axis=1),
        ]
    )
    states = np.concatenate(
        [
            hs[keep_pair],
            np.repeat(hs[a_only, 1:2], 2, axis=1),
            np.repeat(hs[b_only, 0:1], 2, axis=1),
        ]
    )
    return remap[vars_].reshape(-1, 2), states.reshape(-1, 2), broken


def components(n: int, edges: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of the graph ``(n, edges)``: ``(count, label per node)``."""
    if len(edges) == 0:
        return n, np.arange(n)
    g = sp.csr_array((np.ones(len(edges), dtype=np.int8), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)


def component_members(k: int, lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(order, starts)``: the nodes of component ``c`` are ``order[starts[c]:starts[c + 1]]``
    (ascending within each component)."""
    order = np.argsort(lab, kind="stable")
    starts = np.concatenate([[0], np.cumsum(np.bincount(lab, minlength=k))])
    return order, starts
