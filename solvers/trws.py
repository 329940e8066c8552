"""TRW-S (sequential tree-reweighted message passing) with its lower bound; see
:mod:`solvers.message_passing` for the schedule and the bound."""

from __future__ import annotations

import numpy as np

from factors import CompiledGraph
from factors.tables import SparseTables

from .base import (
    Outcome,
    Run,
    Solver,
    Status,
    StopReason,
    UnsupportedGraph,
    optimality_tolerance,
    register,
)
from .local_search import Adjacency, coloring
from .message_passing import MPGraph, bp_arrays, trws_arrays
from .pairwise import ensure_feasible, exact_penalty, pairwise_problem, penalised

__all__ = [
    "TRWS",
    "CompactMP",
    "compact_bp",
    "compact_trws",
    "mp_setup",
    "stop_reason",
    "use_compact",
]


def use_compact(graph: CompiledGraph) -> bool:
    """Whether TRW-S / BP run on the compact tables (no dense ``[E, K, K]``): the graph is
    pairwise and has compact pairwise factors. Hard constraints of arity <= 2 then enter as
    the same stated finite penalty as in :mod:`solvers.pairwise` (small dense tables for the
    forbidden pairs only), repaired afterwards by ICM's lexicographic moves and, failing
    that, CP-SAT's nearest feasible labeling."""
    return graph.has_compact and graph.is_pairwise


class CompactMP:
    """Message-passing structure over a compiled graph's pairwise factors as they are stored:
    dense tables, distance tables (Potts, truncated linear / quadratic: messages by O(K)
    distance transforms, see :func:`factors.distance_messages`) and sparse tables (O(K +
    entries)). Half-edge ``2e`` goes from ``edges[e, 0]`` to ``edges[e, 1]``, ``2e + 1`` back
    (the layout of :class:`solvers.local_search.Adjacency`); duplicate edges stay separate
    factors. Same schedule (colour classes) as :class:`solvers.message_passing.MPGraph`.
    """

    def __init__(self, graph: CompiledGraph, unary: np.ndarray, seed: int = 0,
                 extra_edges=None, extra_tables=None) -> None:
        n, K = unary.shape
        edges = np.asarray(graph.edges, dtype=np.intp).reshape(-1, 2)
        E0 = len(edges)
        # extra dense factors after the graph's own (the penalised hard pairs): kind -2
        self.extra_tables = (np.zeros((0, K, K)) if extra_tables is None
                             else np.asarray(extra_tables, dtype=float))
        if extra_edges is not None and len(extra_edges):
            edges = np.concatenate([edges, np.asarray(extra_edges, dtype=np.intp)])
        E = len(edges)
        node = np.empty(2 * E, dtype=np.intp)
        other = np.empty_like(node)
        node[0::2], node[1::2] = edges[:, 0], edges[:, 1]
        other[0::2], other[1::2] = edges[:, 1], edges[:, 0]
        order = np.argsort(node, kind="stable")
        ptr = np.concatenate([[0], np.cumsum(np.bincount(node, minlength=n))])
        self.adj = Adjacency(node, other, None, ptr, order)
        self.graph, self.n, self.K, self.unary = graph, n, K, unary
        self.classes = coloring(n, edges, seed)
        self.cls_of = np.empty(n, dtype=np.int64)
        for c, nodes in enumerate(self.classes):
            self.cls_of[nodes] = c
        H = len(node)
        import scipy.sparse as sp

        self.incoming = sp.csr_array((np.ones(H), (other, np.arange(H))), shape=(n, H))
        fwd = self.cls_of[other] > self.cls_of[node]
        self.n_out = np.bincount(node[fwd], minlength=n)
        self.n_in = np.bincount(node[~fwd], minlength=n)
        pos = np.empty(n, dtype=np.int64)
        self.class_data = []
        for nodes in self.classes:
            pos[nodes] = np.arange(len(nodes))
            hs = (
                order[np.concatenate([np.arange(ptr[i], ptr[i + 1]) for i in nodes])]
                if len(nodes) else np.zeros(0, np.intp)
            )
            m = sp.csr_array(
                (np.ones(len(hs)), (pos[node[hs]], np.arange(len(hs)))), shape=(len(nodes), len(hs))
            )
            f = fwd[hs]
            self.class_data.append((nodes, hs[f], hs[~f], hs, m, f))
        kind, gpos = graph._row_kind
        kind = np.concatenate([kind, np.full(E - E0, -2, np.int64)])
        gpos = np.concatenate([gpos, np.arange(E - E0, dtype=np.int64)])
        self.e_kind, self.e_pos = kind, gpos
        self.h_kind = kind[np.arange(H) >> 1]
        self.h_pos = gpos[np.arange(H) >> 1]

    def beliefs(self, M: np.ndarray) -> np.ndarray:
        return self.unary + (self.incoming @ M if len(M) else 0.0)

    def min_convolve(self, hs: np.ndarray, pre: np.ndarray) -> np.ndarray:
        """``out[k, t] = min_s pre[k, s] + f_{hs[k]}(s, t)`` (unnormalised), per table kind."""
        g = self.graph
        out = np.empty_like(pre)
        hk, hp, rev = self.h_kind[hs], self.h_pos[hs], (hs & 1).astype(bool)
        for code, tabs in ((-1, g.dense_tables), (-2, self.extra_tables)):
            dm = hk == code
            if dm.any():
                T = tabs[hp[dm]]
                T = np.where(rev[dm][:, None, None], np.swapaxes(T, 1, 2), T)
                out[dm] = np.min(pre[dm][:, :, None] + T, axis=1)
        for gi, grp in enumerate(g.compact):
            sel = hk == gi
            if not sel.any():
                continue
            if isinstance(grp, SparseTables):
                for r in (False, True):
                    ss = sel & (rev == r)
                    if ss.any():
                        out[ss] = grp.messages(pre[ss], hp[ss], transpose=r)
            else:
                out[sel] = grp.messages(pre[sel], hp[sel])
        return out

    def message(self, hs: np.ndarray, src_belief: np.ndarray, M: np.ndarray) -> np.ndarray:
        """New (normalised) messages on half-edges ``hs`` from their senders' beliefs."""
        m = self.min_convolve(hs, src_belief - M[hs ^ 1])
        return m - m.min(axis=1, keepdims=True)

    def pair_rows(self, hs: np.ndarray, x_other: np.ndarray) -> np.ndarray:
        """``f_h(s, x_other)`` over the sender's states ``s`` for half-edges ``hs``."""
        out = np.empty((len(hs), self.K))
        e, rev = hs >> 1, (hs & 1).astype(bool)
        extra = self.e_kind[e] == -2
        for side in (0, 1):
            sel = (rev == bool(side)) & ~extra
            if sel.any():
                out[sel] = self.graph.pair_rows(e[sel], x_other[sel], side)
            sel = (rev == bool(side)) & extra
            if sel.any():
                t = self.extra_tables[self.e_pos[e[sel]]]
                o = x_other[sel]
                r = np.arange(len(o))
                out[sel] = t[r, :, o] if side == 0 else t[r, o, :]
        return out


def _compact_decode(g: CompactMP, M: np.ndarray) -> np.ndarray:
    """:func:`solvers.message_passing.decode` on a :class:`CompactMP`."""
    x = np.zeros(g.n, dtype=np.intp)
    adj = g.adj
    for nodes, _, _, hs, m, f in g.class_data:
        if not len(nodes):
            continue
        done = ~f
        contrib = np.empty((len(hs), g.K))
        if done.any():
            h = hs[done]
            contrib[done] = g.pair_rows(h, x[adj.other[h]])
        if (~done).any():
            contrib[~done] = M[hs[~done] ^ 1]
        c = g.unary[nodes] + (m @ contrib if len(hs) else 0.0)
        x[nodes] = np.argmin(c, axis=1)
    return x.astype(np.int64)


def _compact_bound(g: CompactMP, M: np.ndarray) -> float:
    """The TRW-S chain bound of :func:`solvers.message_passing.trws_bound`, with each
    ``min_{s,t} a(s) + f(s, t) + b(t)`` as ``min_t (min-convolution of a)(t) + b(t)``."""
    rho = g.beliefs(M)
    adj = g.adj
    ns = np.maximum(np.maximum(g.n_in, g.n_out), 1).astype(float)
    fwd = np.flatnonzero(g.cls_of[adj.other] > g.cls_of[adj.node])
    b = 0.0
    if len(fwd):
        s = adj.node[fwd]
        a = rho[s] / ns[s, None] - M[fwd ^ 1]
        b = float((g.min_convolve(fwd, a) - M[fwd]).min(axis=1).sum())
    w = (ns - g.n_out) / ns
    return b + float((w * rho.min(axis=1)).sum())


def compact_trws(g: CompactMP, *, max_iter=100, tol=1e-7, time_limit=None, energy=None,
                 report=None):
    """:func:`solvers.message_passing.trws_arrays` on a :class:`CompactMP` (same schedule,
    messages, bound and decoding; no dense tables)."""
    return trws_arrays(g, max_iter=max_iter, tol=tol, time_limit=time_limit, energy=energy,
                       report=report, decode_fn=_compact_decode, bound_fn=_compact_bound)


def compact_bp(g: CompactMP, *, max_iter=100, damping=0.5, tol=1e-6, time_limit=None,
               energy=None, report=None):
    """:func:`solvers.message_passing.bp_arrays` on a :class:`CompactMP`."""
    return bp_arrays(g, max_iter=max_iter, damping=damping, tol=tol, time_limit=time_limit,
                     energy=energy, report=report, decode_fn=_compact_decode)


def compact_setup(graph: CompiledGraph, seed: int, solver: str, penalty="auto"):
    """``(CompactMP, P)``: hard constraints of arity <= 2 at the finite penalty ``P`` (0
    without any; ``"auto"``: one plus the total range of the soft terms, an upper bound of
    :func:`solvers.pairwise.exact_penalty`'s), padded states at ``10 (1 + range + P)``."""
    if not graph.is_pairwise:
        raise UnsupportedGraph(f"{solver} handles pairwise graphs only")
    unary = np.array(graph.unary, dtype=float)
    mask = graph.state_mask
    um = np.where(mask, unary, np.nan)
    rng = float(np.nansum(np.nanmax(um, axis=1) - np.nanmin(um, axis=1))) if len(um) else 0.0
    if len(graph.dense_index):
        rng += float(np.ptp(graph.dense_tables.reshape(len(graph.dense_index), -1), 1).sum())
    for grp in graph.compact:
        e = graph.edges[grp.index]
        k = np.maximum(graph.n_states[e[:, 0]], graph.n_states[e[:, 1]])
        rng += float(grp.value_range(k).sum())
    P, extra_e, extra_t = 0.0, None, None
    if graph.has_hard:
        if isinstance(penalty, str):
            if penalty != "auto":
                raise ValueError(f"penalty must be 'auto' or a positive number, got {penalty!r}")
            P = 1.0 + rng
        else:
            P = float(penalty)
        if not (np.isfinite(P) and P > 0):
            raise ValueError(f"penalty must be positive and finite, got {P}")
        hv, hs = graph.hard_pairs
        single = hv[:, 0] == hv[:, 1]
        np.add.at(unary, (hv[single, 0], hs[single, 0]), P)
        hv, hs = hv[~single], hs[~single]
        sw = hv[:, 0] > hv[:, 1]
        extra_e = np.where(sw[:, None], hv[:, ::-1], hv)
        hs = np.where(sw[:, None], hs[:, ::-1], hs)
        extra_t = np.zeros((len(hv), unary.shape[1], unary.shape[1]))
        extra_t[np.arange(len(hv)), hs[:, 0], hs[:, 1]] = P
    if not mask.all():
        unary = np.where(mask, unary, 10.0 * (1.0 + rng + P))
    return CompactMP(graph, unary, seed, extra_e, extra_t), P


def penalised_energy(graph: CompiledGraph, P: float):
    """The energy message passing minimises: soft energy plus ``P`` per broken constraint."""
    if not graph.has_hard:
        return lambda x: float(graph.soft_energy(x))
    return lambda x: float(graph.soft_energy(x) + P * graph.violations(x))


def compact_repair(graph: CompiledGraph, x, seed: int, time_limit):
    """``(labels, infeasible)``: ICM's lexicographic (violations, energy) moves on the compact
    tables from ``x``, then CP-SAT's nearest feasible labeling when still infeasible."""
    x = np.asarray(x, dtype=np.int64)
    if not graph.has_hard or bool(graph.is_feasible(x)):
        return x, False
    from .base import Run
    from .feasibility import RepairStatus
    from .feasibility import repair as cp_repair
    from .icm import _ICMEngine

    x = _ICMEngine(graph, seed).run(x, 50, Run(graph, None, None))[0]
    if bool(graph.is_feasible(x)) or (time_limit is not None and time_limit <= 0):
        return x, False
    y, st = cp_repair(graph, x, seed=seed,
                      time_limit=10.0 if time_limit is None else min(10.0, time_limit))
    return np.asarray(y, dtype=np.int64), st == RepairStatus.INFEASIBLE


def mp_setup(graph: CompiledGraph, penalty, seed: int, solver: str):
    """Pairwise problem, penalised arrays (padded states at a large finite cost), MPGraph."""
    p = pairwise_problem(graph, solver)
    unary, edges, tables, P = penalised(p, penalty)
    mask = np.arange(unary.shape[1])[None] < p.n_states[:, None]
    if not mask.all():
        big = 10.0 * (exact_penalty(p) + P)
        unary = np.where(mask, unary, big)
    return p, unary, edges, tables, P, MPGraph.build(unary, edges, tables, seed)


@register
class TRWS(Solver):
    """TRW-S: monotone lower bound, joint decoding in the sequential order.

    Parameters
    ----------
    max_iter : int
        Forward+backward passes.
    tol : float
        Stop when the bound changes by less than ``tol * (1 + |bound|)``.
    penalty : "auto" or float
        Finite penalty for hard constraints (then repair; see :mod:`solvers.pairwise`).
    time_limit : float or None
    seed : int
        Colouring (the sequential order).

    Notes
    -----
    ``info["bounds"]`` lists the bound after every forward pass (non-decreasing). The bound is
    a bound of the local-polytope LP, so never above ``milp``'s LP value; on trees it reaches
    the optimum. With hard constraints it bounds the penalised energy, which is at most the
    constrained optimum, so it stays valid.
    """

    name = "trws"
    exact = False
    max_arity = 2

    def __init__(
        self,
        *,
        max_iter: int = 200,
        tol: float = 1e-9,
        penalty: float | str = "auto",
        time_limit: float | None = None,
        seed: int = 0,
    ):
        self.max_iter = max_iter
        self.tol = tol
        self.penalty = penalty
        self.time_limit = time_limit
        self.seed = seed

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        if use_compact(graph):
            return self._solve_compact(graph, init, run)
        p, unary, edges, tables, P, g = mp_setup(graph, self.penalty, self.seed, "trws")
        if init is not None:
            run.report(init)

        def energy(x):
            return float(p.soft_energy(x) + P * p.violations(x).sum()) if p.has_hard else float(p.soft_energy(x))

        def rep(x, e, b):
            feas = not p.has_hard or not p.violations(x).any()
            return run.report(x if feas else None, bound=b + p.constant)

        x, _, bounds, conv = trws_arrays(
            g, max_iter=self.max_iter, tol=self.tol, time_limit=run.time_left(), energy=energy, report=rep
        )
        stop = stop_reason(run, conv)
        x, infeasible = ensure_feasible(
            graph, p, x, unary, edges, tables, self.seed, time_limit=run.time_left()
        )
        if init is not None and graph.energy(init) < graph.energy(x):
            x = np.asarray(init)
        info = {"bounds": [b + p.constant for b in bounds], "iterations": len(bounds)}
        if p.has_hard:
            info.update(hard_constraints="penalty+repair", penalty=P)
        if infeasible:
            return Outcome(x, status=Status.INFEASIBLE, info=info)
        bound = max(bounds) + p.constant if bounds else None
        e = float(graph.energy(x))
        if bound is not None and np.isfinite(e) and e - bound <= optimality_tolerance(e):
            status = Status.OPTIMAL
        else:
            status = Status.FEASIBLE
        return Outcome(x, status=status, bound=bound, info=info, stop_reason=stop)


    def _solve_compact(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        g, P = compact_setup(graph, self.seed, "trws", self.penalty)
        if init is not None:
            run.report(init)

        def rep(x, e, b):
            feas = not graph.has_hard or bool(graph.is_feasible(x))
            return run.report(x if feas else None, bound=b + graph.constant)

        x, _, bounds, conv = compact_trws(
            g, max_iter=self.max_iter, tol=self.tol, time_limit=run.time_left(),
            energy=penalised_energy(graph, P), report=rep,
        )
        stop = stop_reason(run, conv)
        x, infeasible = compact_repair(graph, x, self.seed, run.time_left())
        if init is not None and graph.energy(init) < graph.energy(x):
            x = np.asarray(init)
        info = {"bounds": [b + graph.constant for b in bounds], "iterations": len(bounds),
                "compact_tables": True}
        if graph.has_hard:
            info.update(hard_constraints="penalty+repair", penalty=P)
        if infeasible:
            return Outcome(x, status=Status.INFEASIBLE, info=info)
        bound = max(bounds) + graph.constant if bounds else None
        e = float(graph.energy(x))
        ok = bound is not None and np.isfinite(e) and e - bound <= optimality_tolerance(e)
        return Outcome(x, status=Status.OPTIMAL if ok else Status.FEASIBLE, bound=bound,
                       info=info, stop_reason=stop)


def stop_reason(run: Run, converged: bool) -> StopReason:
    """Why a message-passing loop ended (the callback, the clock, its tolerance, its budget)."""
    if run.stopped:
        return StopReason.CALLBACK
    if run.out_of_time():
        return StopReason.TIME_LIMIT
    return StopReason.CONVERGED if converged else StopReason.ITERATION_LIMIT
