"""Local search on pairwise energies: vectorised ICM by colour classes, and tabu search over
single-variable moves and (binary) pair flips. Anytime, from any start.

Hot paths work on a half-edge CSR structure (:class:`Adjacency`): every move updates the local
cost table ``C[i, k]`` (energy of variable ``i`` taking label ``k`` given its neighbours) of the
moved variables' neighbours with a few array operations; no Python loop over edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from factors import CompiledGraph

from .base import Outcome, Run, Solver, Status, register
from .pairwise import ensure_feasible, pairwise_problem, penalised

__all__ = [
    "Adjacency",
    "coloring",
    "icm_arrays",
    "tabu_arrays",
    "TabuSearch",
]


@dataclass(frozen=True)
class Adjacency:
    """Half-edges sorted by their node: half-edge ``h`` of edge ``e = h // 2``.

    ``node[h]`` owns it, ``other[h]`` is the neighbour, ``table[h][k_node, k_other]``.
    ``order`` lists half-edges grouped by node with ``ptr`` (CSR).
    """

    node: np.ndarray
    other: np.ndarray
    table: np.ndarray
    ptr: np.ndarray
    order: np.ndarray

    @classmethod
    def build(cls, n: int, edges: np.ndarray, tables: np.ndarray) -> Adjacency:
        edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
        node = np.empty(2 * len(edges), dtype=np.intp)
        other = np.empty_like(node)
        node[0::2], node[1::2] = edges[:, 0], edges[:, 1]
        other[0::2], other[1::2] = edges[:, 1], edges[:, 0]
        K = tables.shape[1] if tables.ndim == 3 else 1
        table = np.empty((2 * len(edges), K, K))
        table[0::2] = tables
        table[1::2] = np.transpose(tables, (0, 2, 1))
        order = np.argsort(node, kind="stable")
        ptr = np.concatenate([[0], np.cumsum(np.bincount(node, minlength=n))])
        return cls(node, other, table, ptr, order)

    def local_costs(self, unary: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``C[i, k] = unary[i, k] + sum over neighbours j of table(i, j)[k, x_j]``."""
        C = unary.astype(float, copy=True)
        if len(self.node):
            contrib = self.table[np.arange(len(self.node)), :, x[self.other]]
            np.add.at(C, self.node, contrib)
        return C


def coloring(n: int, edges: np.ndarray, seed: int = 0) -> list[np.ndarray]:
    """Independent sets covering the nodes (vectorised Jones-Plassmann colouring).

    Each round takes the remaining nodes whose random priority beats every remaining
    neighbour's; no two nodes of one class share an edge.
    """
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    rng = np.random.default_rng(seed)
    prio = rng.permutation(n).astype(np.int64)
    alive = np.ones(n, dtype=bool)
    a = np.concatenate([edges[:, 0], edges[:, 1]])
    b = np.concatenate([edges[:, 1], edges[:, 0]])
    classes = []
    while alive.any():
        live = alive[a] & alive[b]
        best = np.full(n, -1, dtype=np.int64)
        np.maximum.at(best, a[live], prio[b[live]])
        pick = alive & (prio > best)
        classes.append(np.flatnonzero(pick))
        alive &= ~pick
    return classes


def _class_matrices(adj: Adjacency, classes: list[np.ndarray], n: int):
    """Per colour class: its nodes, its half-edges and the node-by-half-edge sum matrix."""
    out = []
    for cl in classes:
        hs = (
            np.concatenate([adj.order[adj.ptr[i] : adj.ptr[i + 1]] for i in cl])
            if len(cl)
            else np.zeros(0, np.intp)
        )
        pos = np.full(n, -1, dtype=np.intp)
        pos[cl] = np.arange(len(cl))
        M = sp.csr_array(
            (np.ones(len(hs)), (pos[adj.node[hs]], np.arange(len(hs)))), shape=(len(cl), len(hs))
        )
        out.append((cl, hs, M))
    return out


def icm_arrays(
    unary: np.ndarray,
    edges: np.ndarray,
    tables: np.ndarray,
    x: np.ndarray,
    n_states: np.ndarray | None = None,
    *,
    active: np.ndarray | None = None,
    max_sweeps: int = 100,
    seed: int = 0,
) -> np.ndarray:
    """Iterated conditional modes, all nodes of one colour class updated at once.

    Parameters
    ----------
    unary, edges, tables : arrays
        Pairwise energy (``unary[n, K]``, ``tables[E, K, K]``).
    x : ndarray of int, shape (n,)
        Start.
    n_states : ndarray of int, optional
        Valid states per variable (padded states are never chosen).
    active : ndarray of bool, optional
        Only these variables move.
    max_sweeps : int
        Stop after this many sweeps (or at a fixed point).

    Returns
    -------
    ndarray of int64, shape (n,)
    """
    n, K = unary.shape
    x = np.asarray(x, dtype=np.intp).copy()
    u = unary
    if n_states is not None:
        u = np.where(np.arange(K)[None] < np.asarray(n_states)[:, None], unary, np.inf)
    adj = Adjacency.build(n, edges, tables)
    classes = coloring(n, edges, seed)
    if active is not None:
        classes = [c[active[c]] for c in classes]
    mats = _class_matrices(adj, [c for c in classes if len(c)], n)
    for _ in range(max_sweeps):
        changed = False
        for cl, hs, M in mats:
            C = u[cl] + (M @ adj.table[hs, :, x[adj.other[hs]]] if len(hs) else 0.0)
            cur = C[np.arange(len(cl)), x[cl]]
            best = np.argmin(C, axis=1)
            move = C[np.arange(len(cl)), best] < cur - 1e-12
            if move.any():
                x[cl[move]] = best[move]
                changed = True
        if not changed:
            break
    return x.astype(np.int64)


def tabu_arrays(
    unary: np.ndarray,
    edges: np.ndarray,
    tables: np.ndarray,
    x: np.ndarray,
    n_states: np.ndarray | None = None,
    *,
    max_iter: int = 10000,
    tenure: int | None = None,
    pair_moves: bool = True,
    time_limit: float | None = None,
    patience: int | None = None,
    seed: int = 0,
    report=None,
) -> tuple[np.ndarray, float]:
    """Tabu search over single-variable moves and, for binary energies, pair flips.

    Each iteration applies the best move whose variables are not tabu (a tabu move is allowed
    when it reaches a new best energy), then forbids moving those variables for ``tenure``
    iterations. Returns the best labelling seen and its energy (penalised energy if penalties
    are in the tables).

    Parameters
    ----------
    report : callable(labels, energy) -> bool, optional
        Called on each new best; returning True stops the search.
    """
    import time

    t0 = time.perf_counter()
    n, K = unary.shape
    rng = np.random.default_rng(seed)
    u = unary
    if n_states is not None:
        u = np.where(np.arange(K)[None] < np.asarray(n_states)[:, None], unary, np.inf)
    x = np.asarray(x, dtype=np.intp).copy()
    adj = Adjacency.build(n, edges, tables)
    C = adj.local_costs(u, x)
    edges = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
    binary = K == 2 and pair_moves and len(edges) > 0
    ea, eb = edges[:, 0], edges[:, 1]
    energy = float(C[np.arange(n), x].sum() - 0.5 * (C[np.arange(n), x] - u[np.arange(n), x]).sum())
    best_x, best_e = x.copy(), energy
    tenure = tenure if tenure is not None else max(5, min(50, n // 10))
    patience = patience if patience is not None else max(50, 2 * n)
    tabu_until = np.zeros(n, dtype=np.int64)
    since_best = 0
    ar = np.arange(n)
    tie = rng.random(n) * 1e-12
    for it in range(1, max_iter + 1):
        cur = C[ar, x]
        Cm = C.copy()
        Cm[ar, x] = np.inf
        kbest = np.argmin(Cm, axis=1)
        d1 = Cm[ar, kbest] - cur + tie
        allowed = tabu_until < it
        asp = energy + d1 < best_e - 1e-12
        d1m = np.where(allowed | asp, d1, np.inf)
        i1 = int(np.argmin(d1m))
        g1 = d1m[i1]
        g2, e2 = np.inf, -1
        if binary:
            xa, xb = x[ea], x[eb]
            T = tables
            corr = (
                T[np.arange(len(ea)), 1 - xa, 1 - xb]
                - T[np.arange(len(ea)), 1 - xa, xb]
                - T[np.arange(len(ea)), xa, 1 - xb]
                + T[np.arange(len(ea)), xa, xb]
            )
            d2 = d1[ea] + d1[eb] + corr
            ok = (allowed[ea] & allowed[eb]) | (energy + d2 < best_e - 1e-12)
            d2 = np.where(ok, d2, np.inf)
            e2 = int(np.argmin(d2))
            g2 = d2[e2]
        if not np.isfinite(min(g1, g2)):
            break
        if g2 < g1:
            movers = [(int(ea[e2]), 1 - int(x[ea[e2]])), (int(eb[e2]), 1 - int(x[eb[e2]]))]
            energy += float(g2)
        else:
            movers = [(i1, int(kbest[i1]))]
            energy += float(g1)
        for i, k in movers:
            old = x[i]
            hs = adj.order[adj.ptr[i] : adj.ptr[i + 1]]
            rev = hs ^ 1
            C[adj.other[hs]] += adj.table[rev, :, k] - adj.table[rev, :, old]
            x[i] = k
            tabu_until[i] = it + tenure + rng.integers(0, 3)
        if energy < best_e - 1e-12:
            best_e, best_x = energy, x.copy()
            since_best = 0
            if report is not None and report(best_x, best_e):
                break
        else:
            since_best += 1
            if since_best > patience:
                break
        if time_limit is not None and (it & 31) == 0 and time.perf_counter() - t0 > time_limit:
            break
    return best_x.astype(np.int64), best_e


@register
class TabuSearch(Solver):
    """Tabu search over single moves and pair flips (binary), from ICM's fixed point or ``init``.

    Pairwise graphs; hard constraints through the stated penalty then repair (see
    :mod:`solvers.pairwise`).

    Parameters
    ----------
    max_iter : int
    tenure : int or None
        Iterations a moved variable stays tabu (default ``clip(n // 10, 5, 50)``).
    pair_moves : bool
        Also consider flipping both ends of an edge (binary graphs).
    init_method : {"icm", "unary", "zeros"}
        Start when no ``init`` is given.
    penalty : "auto" or float
    time_limit : float or None
    seed : int
    """

    name = "tabu"
    exact = False
    max_arity = 2

    def __init__(
        self,
        *,
        max_iter: int = 5000,
        tenure: int | None = None,
        pair_moves: bool = True,
        init_method: str = "icm",
        penalty: float | str = "auto",
        time_limit: float | None = None,
        seed: int = 0,
    ):
        self.max_iter = max_iter
        self.tenure = tenure
        self.pair_moves = pair_moves
        self.init_method = init_method
        self.penalty = penalty
        self.time_limit = time_limit
        self.seed = seed

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        p = pairwise_problem(graph, "tabu")
        unary, edges, tables, P = penalised(p, self.penalty)
        x0 = start_labels(graph, p, unary, edges, tables, init, self.init_method, self.seed)
        if not p.violations(x0).any():
            run.report(x0)

        def rep(lab, e):
            return run.report(lab) if not p.violations(lab).any() else run.stopped

        x, _ = tabu_arrays(
            unary,
            edges,
            tables,
            x0,
            p.n_states,
            max_iter=self.max_iter,
            tenure=self.tenure,
            pair_moves=self.pair_moves,
            time_limit=run.time_left(),
            seed=self.seed,
            report=rep,
        )
        x, infeasible = ensure_feasible(
            graph, p, x, unary, edges, tables, self.seed, time_limit=run.time_left()
        )
        info = {"hard_constraints": "penalty+repair", "penalty": P} if p.has_hard else {}
        if infeasible:
            return Outcome(x, status=Status.INFEASIBLE, info=info)
        return Outcome(x, status=Status.FEASIBLE, info=info)


def start_labels(graph, p, unary, edges, tables, init, method: str, seed: int) -> np.ndarray:
    """A starting labelling: ``init`` if given, else by ``method`` (icm/unary/zeros)."""
    if init is not None:
        return np.asarray(init, dtype=np.int64).copy()
    if method == "zeros":
        return np.zeros(p.n, dtype=np.int64)
    if method not in ("icm", "unary"):
        raise ValueError(f"init_method must be 'icm', 'unary' or 'zeros', got {method!r}")
    K = unary.shape[1]
    u = np.where(np.arange(K)[None] < p.n_states[:, None], unary, np.inf)
    x = np.argmin(u, axis=1).astype(np.int64)
    if method == "icm":
        x = icm_arrays(unary, edges, tables, x, p.n_states, seed=seed)
    return x
