"""Loopy min-sum belief propagation with damping (any number of states), joint decoding."""

from __future__ import annotations

import numpy as np

from factors import CompiledGraph

from .base import Outcome, Run, Solver, Status, register
from .message_passing import bp_arrays
from .pairwise import ensure_feasible
from .trws import (
    compact_bp,
    compact_repair,
    compact_setup,
    mp_setup,
    penalised_energy,
    stop_reason,
    use_compact,
)

__all__ = ["BeliefPropagation"]


@register
class BeliefPropagation(Solver):
    """Min-sum loopy BP (parallel updates, damping), decoded jointly in a sequential order.

    Never per-variable max-marginals: each node's label is chosen given its already decoded
    neighbours' labels (and the messages of the rest); the best decoded labelling over the
    iterations is returned. No bound.

    Parameters
    ----------
    max_iter : int
    damping : float
        ``M = damping * M_old + (1 - damping) * M_new``, in [0, 1).
    tol : float
        Converged when no message changes by more than this.
    penalty : "auto" or float
        Finite penalty for hard constraints (then repair).
    time_limit : float or None
    seed : int
    """

    name = "bp"
    exact = False
    max_arity = 2

    def __init__(
        self,
        *,
        max_iter: int = 100,
        damping: float = 0.5,
        tol: float = 1e-6,
        penalty: float | str = "auto",
        time_limit: float | None = None,
        seed: int = 0,
    ):
        self.max_iter = max_iter
        self.damping = damping
        self.tol = tol
        self.penalty = penalty
        self.time_limit = time_limit
        self.seed = seed

    def _solve(self, graph: CompiledGraph, init, run: Run) -> Outcome:
        if not 0.0 <= float(self.damping) < 1.0:
            raise ValueError(f"damping must be in [0, 1), got {self.damping}")
        if use_compact(graph):  # compact tables: no dense [E, K, K]
            g, P = compact_setup(graph, self.seed, "bp", self.penalty)
            if init is not None:
                run.report(init)

            def rep_c(x, e):
                feas = not graph.has_hard or bool(graph.is_feasible(x))
                return run.report(x) if feas else run.stopped

            x, _, conv = compact_bp(
                g, max_iter=self.max_iter, damping=self.damping, tol=self.tol,
                time_limit=run.time_left(), energy=penalised_energy(graph, P), report=rep_c,
            )
            stop = stop_reason(run, conv)
            x, infeasible = compact_repair(graph, x, self.seed, run.time_left())
            if init is not None and graph.energy(init) < graph.energy(x):
                x = np.asarray(init)
            info = {"compact_tables": True}
            if graph.has_hard:
                info.update(hard_constraints="penalty+repair", penalty=P)
            if infeasible:
                return Outcome(x, status=Status.INFEASIBLE, info=info)
            return Outcome(x, status=Status.FEASIBLE, info=info, stop_reason=stop)
        p, unary, edges, tables, P, g = mp_setup(graph, self.penalty, self.seed, "bp")
        if init is not None:
            run.report(init)

        def energy(x):
            return float(p.soft_energy(x) + P * p.violations(x).sum()) if p.has_hard else float(p.soft_energy(x))

        def rep(x, e):
            feas = not p.has_hard or not p.violations(x).any()
            return run.report(x) if feas else run.stopped

        x, _, conv = bp_arrays(
            g, max_iter=self.max_iter, damping=self.damping, tol=self.tol,
            time_limit=run.time_left(), energy=energy, report=rep,
        )
        stop = stop_reason(run, conv)
        x, infeasible = ensure_feasible(
            graph, p, x, unary, edges, tables, self.seed, time_limit=run.time_left()
        )
        if init is not None and graph.energy(init) < graph.energy(x):
            x = np.asarray(init)
        info = {"hard_constraints": "penalty+repair", "penalty": P} if p.has_hard else {}
        if infeasible:
            return Outcome(x, status=Status.INFEASIBLE, info=info)
        return Outcome(x, status=Status.FEASIBLE, info=info, stop_reason=stop)
