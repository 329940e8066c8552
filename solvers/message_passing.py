"""Vectorised min-sum message passing on pairwise energies (any number of states).

Messages live on half-edges (see :class:`solvers.local_search.Adjacency`): ``M[h]`` goes from
``node[h]`` to ``other[h]`` and is a function of the receiver's label. Sequential schedules
(TRW-S, and the joint decoding of both methods) follow an order sorted by colour class: no edge
joins two nodes of one class, so updating a whole class at once is exactly a sequential sweep,
done with one array operation per class.

TRW-S (Kolmogorov 2006) with monotonic chains: ``gamma_s = 1 / max(n_in(s), n_out(s), 1)``.
Its lower bound, evaluated after each forward pass, is the chain decomposition's

    sum over forward edges (s, t) of  min [ rho_s(x_s) / n_s + rho_st(x_s, x_t) ]
      + sum over s of  (n_s - n_out(s)) / n_s * min rho_s(x_s)

with the reparameterised ``rho_s = theta_s + sum of incoming messages`` and
``rho_st = theta_st - M_ts(x_s) - M_st(x_t)``: the energy is exactly the sum of those terms
for any messages, so this is a valid bound at every iteration (and the usual TRW-S bound).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .local_search import Adjacency, coloring

__all__ = ["MPGraph", "bp_arrays", "trws_arrays", "decode"]


@dataclass
class MPGraph:
    """Precomputed structure for message passing on one pairwise energy."""

    n: int
    K: int
    unary: np.ndarray
    adj: Adjacency
    classes: list
    cls_of: np.ndarray
    incoming: sp.csr_array  # [n, 2E]: sums messages M[h] into other[h]
    class_data: list  # per class: (nodes, fwd half-edges, bwd half-edges, all half-edges, M_all)
    n_in: np.ndarray
    n_out: np.ndarray

    @classmethod
    def build(cls, unary: np.ndarray, edges: np.ndarray, tables: np.ndarray, seed: int = 0) -> MPGraph:
        n, K = unary.shape
        edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
        adj = Adjacency.build(n, edges, np.asarray(tables, dtype=float).reshape(-1, K, K))
        classes = coloring(n, edges, seed)
        cls_of = np.empty(n, dtype=np.int64)
        for c, nodes in enumerate(classes):
            cls_of[nodes] = c
        H = len(adj.node)
        incoming = sp.csr_array((np.ones(H), (adj.other, np.arange(H))), shape=(n, H))
        fwd = cls_of[adj.other] > cls_of[adj.node]
        n_out = np.bincount(adj.node[fwd], minlength=n)
        n_in = np.bincount(adj.node[~fwd], minlength=n)
        pos = np.empty(n, dtype=np.int64)
        class_data = []
        for nodes in classes:
            pos[nodes] = np.arange(len(nodes))
            hs = adj.order[np.concatenate([np.arange(adj.ptr[i], adj.ptr[i + 1]) for i in nodes])] if len(nodes) else np.zeros(0, np.intp)
            m = sp.csr_array((np.ones(len(hs)), (pos[adj.node[hs]], np.arange(len(hs)))), shape=(len(nodes), len(hs)))
            f = fwd[hs]
            class_data.append((nodes, hs[f], hs[~f], hs, m, f))
        return cls(n, K, unary, adj, classes, cls_of, incoming, class_data, n_in, n_out)

    def beliefs(self, M: np.ndarray) -> np.ndarray:
        """``theta_s + sum of incoming messages`` for every node."""
        return self.unary + (self.incoming @ M if len(M) else 0.0)

    def message(self, hs: np.ndarray, src_belief: np.ndarray, M: np.ndarray) -> np.ndarray:
        """New messages on half-edges ``hs`` from beliefs of their senders (normalised)."""
        pre = src_belief - M[hs ^ 1]
        m = np.min(pre[:, :, None] + self.adj.table[hs], axis=1)
        return m - m.min(axis=1, keepdims=True)


def decode(g: MPGraph, M: np.ndarray) -> np.ndarray:
    """Joint decoding in colour-class order: each node takes the label minimising its unary,
    the pair terms with already decoded neighbours and the messages from the others."""
    x = np.zeros(g.n, dtype=np.intp)
    adj = g.adj
    for nodes, _, _, hs, m, f in g.class_data:
        if not len(nodes):
            continue
        done = ~f  # neighbours in earlier classes are decoded
        contrib = np.empty((len(hs), g.K))
        if done.any():
            h = hs[done]
            contrib[done] = adj.table[h, :, x[adj.other[h]]]
        if (~done).any():
            h = hs[~done]
            contrib[~done] = M[h ^ 1]
        c = g.unary[nodes] + (m @ contrib if len(hs) else 0.0)
        x[nodes] = np.argmin(c, axis=1)
    return x.astype(np.int64)


def trws_bound(g: MPGraph, M: np.ndarray) -> float:
    """The chain-decomposition lower bound (see module docstring), valid for any messages."""
    rho = g.beliefs(M)
    adj = g.adj
    ns = np.maximum(np.maximum(g.n_in, g.n_out), 1).astype(float)
    fwd = np.flatnonzero(g.cls_of[adj.other] > g.cls_of[adj.node])
    s = adj.node[fwd]
    pair = adj.table[fwd] - M[fwd ^ 1][:, :, None] - M[fwd][:, None, :]
    tot = (rho[s] / ns[s, None])[:, :, None] + pair
    b = float(tot.reshape(len(fwd), -1).min(axis=1).sum()) if len(fwd) else 0.0
    w = (ns - g.n_out) / ns
    return b + float((w * rho.min(axis=1)).sum())


def trws_arrays(
    g: MPGraph,
    *,
    max_iter: int = 100,
    tol: float = 1e-7,
    time_limit: float | None = None,
    energy=None,
    report=None,
    decode_fn=None,
    bound_fn=None,
):
    """TRW-S: forward and backward passes over the colour-class order.

    Returns ``(best_labels, best_energy, bounds, converged)`` where ``bounds`` lists the bound
    after each forward pass. ``energy(labels)`` scores decoded labellings; ``report(labels,
    energy, bound)`` returning True stops. ``decode_fn(g, M)`` and ``bound_fn(g, M)`` default
    to :func:`decode` and :func:`trws_bound` (the compact tables' graph brings its own).
    """
    import time

    decode_fn = decode if decode_fn is None else decode_fn
    bound_fn = trws_bound if bound_fn is None else bound_fn
    t0 = time.perf_counter()
    adj = g.adj
    M = np.zeros((len(adj.node), g.K))
    ns = np.maximum(np.maximum(g.n_in, g.n_out), 1).astype(float)
    gamma = 1.0 / ns
    bounds: list[float] = []
    best_x, best_e = None, np.inf
    converged = False
    for _ in range(max_iter):
        for direction in (0, 1):
            seq = g.class_data if direction == 0 else g.class_data[::-1]
            for nodes, hf, hb, hs, m, _f in seq:
                out = hf if direction == 0 else hb
                if not len(out):
                    continue
                rho = g.unary[nodes] + (m @ M[hs ^ 1] if len(hs) else 0.0)
                pos = np.searchsorted(nodes, adj.node[out]) if _sorted(nodes) else _index(nodes, adj.node[out])
                src = gamma[adj.node[out], None] * rho[pos]
                M[out] = g.message(out, src, M)
            if direction == 0:
                bounds.append(bound_fn(g, M))
        x = decode_fn(g, M)
        e = energy(x) if energy is not None else np.nan
        if e < best_e:
            best_x, best_e = x, e
        if report is not None and report(best_x, best_e, max(bounds)):
            break
        if len(bounds) > 1 and abs(bounds[-1] - bounds[-2]) <= tol * (1.0 + abs(bounds[-1])):
            converged = True
            break
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            break
    if best_x is None:
        best_x = decode_fn(g, M)
        best_e = energy(best_x) if energy is not None else np.nan
    return best_x, best_e, bounds, converged


def _sorted(a: np.ndarray) -> bool:
    return bool(np.all(a[1:] >= a[:-1]))


def _index(nodes: np.ndarray, q: np.ndarray) -> np.ndarray:
    order = np.argsort(nodes)
    return order[np.searchsorted(nodes[order], q)]


def bp_arrays(
    g: MPGraph,
    *,
    max_iter: int = 100,
    damping: float = 0.5,
    tol: float = 1e-6,
    time_limit: float | None = None,
    energy=None,
    report=None,
    decode_fn=None,
):
    """Loopy min-sum BP, all messages updated at once with damping.

    Returns ``(best_labels, best_energy, converged)``; labellings come from ``decode_fn(g, M)``
    (default :func:`decode`). ``g`` needs ``K``, ``adj.node``, ``beliefs(M)`` and
    ``message(h, rho, M)``: an :class:`MPGraph` or the compact tables' graph.
    """
    import time

    if not 0.0 <= damping < 1.0:
        raise ValueError(f"damping must be in [0, 1), got {damping}")
    decode_fn = decode if decode_fn is None else decode_fn
    t0 = time.perf_counter()
    H = len(g.adj.node)
    M = np.zeros((H, g.K))
    hs = np.arange(H)
    best_x, best_e = None, np.inf
    converged = False
    for _ in range(max_iter):
        if H:
            rho = g.beliefs(M)
            new = g.message(hs, rho[g.adj.node], M)
            new = damping * M + (1.0 - damping) * new
            delta = float(np.abs(new - M).max())
            M = new
        else:
            delta = 0.0
        x = decode_fn(g, M)
        e = energy(x) if energy is not None else np.nan
        if e < best_e:
            best_x, best_e = x, e
        if report is not None and report(best_x, best_e):
            break
        if delta <= tol:
            converged = True
            break
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            break
    if best_x is None:
        best_x = decode_fn(g, M)
        best_e = energy(best_x) if energy is not None else np.nan
    return best_x, best_e, converged
