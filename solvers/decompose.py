"""Decomposition: independent connected components solved separately, with any solver.

The energy of a graph whose factors never join two components is the sum of the components'
energies, so each component can be minimised alone; bounds add up, and the result is
``OPTIMAL`` only when every component's is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from factors import CompiledGraph, FactorGraph

from .base import Outcome, Run, Solver, Status, StopReason, UnsupportedGraph, get, register
from .qpbo_kernel import component_members, components

__all__ = [
    "Decompose",
    "combine_status",
    "combine_stop",
    "graph_components",
    "stated_error",
    "subgraph",
]


def _links(graph: CompiledGraph) -> np.ndarray:
    """Pairs of variables that share a factor (chains for larger scopes)."""
    parts = [np.asarray(graph.edges, dtype=np.int64).reshape(-1, 2)]
    for g in graph.higher:
        if len(g):
            s = np.asarray(g.scopes)
            parts += [s[:, [k, k + 1]] for k in range(s.shape[1] - 1)]
    for scopes, _ in graph.forbidden:
        s = np.asarray(scopes)
        if len(s) and s.shape[1] > 1:
            parts += [s[:, [k, k + 1]] for k in range(s.shape[1] - 1)]
    if len(graph.excl_vars):
        parts.append(np.asarray(graph.excl_vars))
    if len(graph.amo_vars):
        v = np.asarray(graph.amo_vars)
        grp = np.repeat(np.arange(len(graph.amo_ptr) - 1), np.diff(graph.amo_ptr))
        same = grp[1:] == grp[:-1]
        parts.append(np.stack([v[:-1][same], v[1:][same]], 1))
    return np.concatenate(parts).reshape(-1, 2)


def graph_components(graph: CompiledGraph) -> tuple[int, np.ndarray]:
    """``(count, component label per variable)`` of the graph's factor connectivity."""
    return components(graph.n_variables, _links(graph))


def subgraph(graph: CompiledGraph, nodes: np.ndarray) -> FactorGraph:
    """The factors of ``graph`` inside ``nodes`` (a union of components), renumbered.

    The constant is not carried over.
    """
    nodes = np.asarray(nodes, dtype=np.int64)
    remap = np.full(graph.n_variables, -1, dtype=np.int64)
    remap[nodes] = np.arange(len(nodes))
    inside = np.zeros(graph.n_variables, dtype=bool)
    inside[nodes] = True
    g = FactorGraph()
    ns = graph.n_states[nodes]
    v = g.add_variables(len(nodes), [int(k) for k in ns])
    K = graph.max_states
    if len(nodes):
        if np.all(ns == K):
            g.add_unaries(v, graph.unary[nodes])
        else:
            for k in np.unique(ns):
                sel = np.flatnonzero(ns == k)
                g.add_unaries(v[sel], graph.unary[nodes[sel], : int(k)])
    e = np.asarray(graph.edges)
    if len(e):
        sel = np.flatnonzero(inside[e[:, 0]])
        if len(sel):
            ka, kb = graph.n_states[e[sel, 0]], graph.n_states[e[sel, 1]]
            for a_k, b_k in {(int(a), int(b)) for a, b in zip(ka, kb, strict=True)}:
                s2 = sel[(ka == a_k) & (kb == b_k)]
                g.add_pairwise(remap[e[s2]], graph.pairwise[s2, :a_k, :b_k])
    for hg in graph.higher:
        if not len(hg):
            continue
        s = np.asarray(hg.scopes)
        sel = np.flatnonzero(inside[s[:, 0]])
        if not len(sel):
            continue
        # batched per distinct table shape (usually one): a Python loop per factor is what
        # made large higher-order graphs slow to split
        shapes = graph.n_states[s[sel]]
        ushape, inv = np.unique(shapes, axis=0, return_inverse=True)
        for u, shp in enumerate(ushape):
            rows = sel[inv.reshape(-1) == u]
            sl = (slice(None),) + tuple(slice(0, int(k)) for k in shp)
            g.add_factors(remap[s[rows]], hg.tables[rows][sl])
    for scopes, assign in graph.forbidden:
        s = np.asarray(scopes)
        if len(s):
            sel = inside[s[:, 0]]
            if sel.any():
                g.add_forbidden_batch(remap[s[sel]], np.asarray(assign)[sel])
    for gi in range(len(graph.amo_ptr) - 1):
        lv = np.asarray(graph.amo_vars[graph.amo_ptr[gi] : graph.amo_ptr[gi + 1]])
        if len(lv) and inside[lv[0]]:
            ls = graph.amo_states[graph.amo_ptr[gi] : graph.amo_ptr[gi + 1]]
            g.add_at_most_one(remap[lv].tolist(), np.asarray(ls).tolist())
    if len(graph.excl_vars):
        sel = inside[graph.excl_vars[:, 0]]
        if sel.any():
            g.add_exclusions(remap[graph.excl_vars[sel]], np.asarray(graph.excl_states)[sel])
    return g


def combine_status(statuses: list[Status]) -> Status:
    """OPTIMAL only if all are; INFEASIBLE if any is; UNKNOWN if any is; else FEASIBLE."""
    if any(s == Status.INFEASIBLE for s in statuses):
        return Status.INFEASIBLE
    if all(s == Status.OPTIMAL for s in statuses):
        return Status.OPTIMAL
    if any(s in (Status.UNKNOWN, Status.MODEL_INVALID) for s in statuses):
        return Status.UNKNOWN
    return Status.FEASIBLE


def stated_error(r) -> float:
    """What a part contributes to the quantisation error a whole made of parts states.

    Its own ``quantization_error`` plus, when it is OPTIMAL, half of whatever of its gap that
    error does not cover (its slack within :func:`solvers.optimality_tolerance`): the parts'
    errors and tolerances add up, and stating their sum is what lets OPTIMAL parts make an
    OPTIMAL whole within the one tolerance.
    """
    q = float(r.info.get("quantization_error", 0.0) or 0.0)
    if r.status == Status.OPTIMAL and r.bound is not None and np.isfinite(r.energy):
        q += max(0.0, float(r.energy - r.bound) - 2.0 * q) / 2.0
    return q


def combine_stop(reasons: list[StopReason]) -> StopReason:
    """The stop reason of a run made of parts: the first of callback, time limit, iteration
    limit, converged found among the parts, else completed."""
    for r in (
        StopReason.CALLBACK, StopReason.TIME_LIMIT, StopReason.ITERATION_LIMIT,
        StopReason.CONVERGED,
    ):
        if r in reasons:
            return r
    return StopReason.COMPLETED


@register
class Decompose(Solver):
    """Solve each connected component with ``solver`` (any registered name).

    Parameters
    ----------
    solver : str
        Registered solver for the components.
    solver_params : mapping or None
        Its hyper-parameters.
    time_limit : float or None
        Whole run; each component gets what is left.
    """

    name = "decompose"
    exact = True  # as exact as the component solver: exact with the default

    def __init__(
        self,
        *,
        solver: str = "hybrid",
        solver_params: Mapping[str, Any] | None = None,
        time_limit: float | None = None,
    ):
        self.solver = solver
        self.solver_params = solver_params
        self.time_limit = time_limit

    def check_supported(self, graph: CompiledGraph) -> None:
        """Every component must be in the component solver's scope: checked here, before any
        component is solved, so a refusal is an :class:`UnsupportedGraph` up front."""
        super().check_supported(graph)
        self._planned = None
        cls = get(self.solver)
        checker = cls(**dict(self.solver_params or {}))
        k, lab = graph_components(graph)
        order, bounds_ = component_members(k, lab)
        subs = []
        for c in range(k):
            nodes = order[bounds_[c] : bounds_[c + 1]]
            # one component: the graph itself, not a copy (its constant then sits in the part)
            sub = graph if k == 1 else subgraph(graph, nodes).compile()
            try:
                checker.check_supported(sub)
            except UnsupportedGraph as exc:
                raise UnsupportedGraph(
                    f"decompose: component {c} ({len(nodes)} variables): {exc}"
                ) from None
            subs.append((nodes, sub))
        self._planned = (graph, subs)

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        cls = get(self.solver)
        params = dict(self.solver_params or {})
        planned = getattr(self, "_planned", None)
        self._planned = None
        if planned is None or planned[0] is not graph:
            self.check_supported(graph)
            planned, self._planned = self._planned, None
        subs = planned[1]
        k = len(subs)
        x = np.zeros(graph.n_variables, dtype=np.int64)
        bound = 0.0 if k == 1 and subs[0][1] is graph else float(graph.constant)
        statuses, stops = [], []
        quant = 0.0
        persistent = np.zeros(graph.n_variables, dtype=bool)
        x[:] = graph.unary_argmin() if init is None else init
        for nodes, sub in subs:
            p = dict(params)
            left = run.time_left()
            if left is not None:
                if left <= 0.0 or "time_limit" not in cls.param_names():
                    # out of time (or a component solver without a limit): the rest keep
                    # their start labels, the bound is lost
                    statuses.append(Status.UNKNOWN)
                    stops.append(StopReason.TIME_LIMIT)
                    bound = None
                    break
                p["time_limit"] = left
            s = cls(**p)
            r = s.solve(sub, init=None if init is None else np.asarray(init)[nodes])
            x[nodes] = r.labels
            statuses.append(r.status)
            stops.append(r.stop_reason)
            quant += stated_error(r)
            if r.persistent is not None:
                persistent[nodes] = r.persistent
            elif r.status == Status.OPTIMAL:
                persistent[nodes] = True
            bound = bound + r.bound if (bound is not None and r.bound is not None) else None
            if r.status == Status.INFEASIBLE:
                break
        status = combine_status(statuses) if statuses else Status.OPTIMAL
        info = {"components": int(k), "component_solver": self.solver, "quantization_error": quant}
        return Outcome(x, status=status, bound=bound, persistent=persistent, info=info,
                       stop_reason=combine_stop(stops))
