"""TRW-S (sequential tree-reweighted message passing) with its lower bound; see
:mod:`solvers.message_passing` for the schedule and the bound."""

from __future__ import annotations

import numpy as np

from factors import CompiledGraph

from .base import Outcome, Run, Solver, Status, StopReason, optimality_tolerance, register
from .message_passing import MPGraph, trws_arrays
from .pairwise import ensure_feasible, exact_penalty, pairwise_problem, penalised

__all__ = ["TRWS", "mp_setup", "stop_reason"]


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


def stop_reason(run: Run, converged: bool) -> StopReason:
    """Why a message-passing loop ended (the callback, the clock, its tolerance, its budget)."""
    if run.stopped:
        return StopReason.CALLBACK
    if run.out_of_time():
        return StopReason.TIME_LIMIT
    return StopReason.CONVERGED if converged else StopReason.ITERATION_LIMIT
