"""Pairwise views of a compiled graph for the pairwise-only solvers, and the hard-constraint rule.

Pairwise-only solvers (QPBO, BP, TRW-S, local search) see ``unary [n, K]``, ``edges [E, 2]``,
``tables [E, K, K]`` plus hard constraints as forbidden literal pairs. QPBO keeps those exact
(infinite arcs). The others meet hard constraints through a **stated finite penalty** added to
the tables, then a **repair** step that returns a feasible labelling; the result's ``info``
says ``hard_constraints="penalty+repair"`` and gives the penalty.

Default penalty (``"auto"``): one plus the sum over all soft terms of their range
(max - min). Any labelling that breaks a constraint then costs more than any labelling that
breaks none, so the penalised optimum is the constrained optimum whenever one exists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from factors import CompiledGraph

from .base import UnsupportedGraph

__all__ = [
    "PairwiseProblem",
    "ensure_feasible",
    "exact_penalty",
    "pairwise_problem",
    "penalised",
    "repair",
]


@dataclass(frozen=True)
class PairwiseProblem:
    """A pairwise energy on arrays.

    Attributes
    ----------
    n_states : int64 [n]
    unary : float64 [n, K]
        Padded states (beyond ``n_states``) hold 0 and are listed in ``hard`` as forbidden.
    edges : int64 [E, 2]
    tables : float64 [E, K, K]
    hard_vars, hard_states : int64 [M, 2]
        Forbidden literal pairs (equal variables: a forbidden single state).
    constant : float
    """

    n_states: np.ndarray
    unary: np.ndarray
    edges: np.ndarray
    tables: np.ndarray
    hard_vars: np.ndarray
    hard_states: np.ndarray
    constant: float

    @property
    def n(self) -> int:
        return int(self.unary.shape[0])

    @property
    def has_hard(self) -> bool:
        return len(self.hard_vars) > 0

    def soft_energy(self, x: np.ndarray) -> np.ndarray:
        """Soft energy of ``x[n]`` or ``x[B, n]`` (constant included)."""
        x = np.asarray(x, dtype=np.intp)
        single = x.ndim == 1
        X = x[None] if single else x
        e = self.constant + self.unary[np.arange(self.n)[None], X].sum(axis=1)
        if len(self.edges):
            e = e + self.tables[
                np.arange(len(self.edges))[None], X[:, self.edges[:, 0]], X[:, self.edges[:, 1]]
            ].sum(axis=1)
        return e[0] if single else e

    def violations(self, x: np.ndarray) -> np.ndarray:
        """Per-constraint bool mask of broken hard constraints for one labelling."""
        x = np.asarray(x, dtype=np.intp)
        hv, hs = self.hard_vars, self.hard_states
        return (x[hv[:, 0]] == hs[:, 0]) & (x[hv[:, 1]] == hs[:, 1])


def pairwise_problem(graph: CompiledGraph, solver: str = "this solver") -> PairwiseProblem:
    """The graph as a :class:`PairwiseProblem`; refuses higher-order soft or hard factors."""
    if not graph.is_pairwise:
        raise UnsupportedGraph(f"{solver} handles pairwise graphs only")
    edges, tables = graph.merged_pairwise
    hv, hs = graph.hard_pairs
    K = graph.max_states
    pad = ~graph.state_mask
    if pad.any():
        v, s = np.nonzero(pad)
        hv = np.concatenate([hv, np.stack([v, v], 1)])
        hs = np.concatenate([hs, np.stack([s, s], 1)])
    return PairwiseProblem(
        n_states=np.asarray(graph.n_states, dtype=np.int64),
        unary=np.asarray(graph.unary, dtype=float).reshape(-1, K),
        edges=np.asarray(edges, dtype=np.int64).reshape(-1, 2),
        tables=np.asarray(tables, dtype=float).reshape(-1, K, K),
        hard_vars=np.asarray(hv, dtype=np.int64).reshape(-1, 2),
        hard_states=np.asarray(hs, dtype=np.int64).reshape(-1, 2),
        constant=float(graph.constant),
    )


def exact_penalty(p: PairwiseProblem) -> float:
    """One plus the total range of the soft terms (valid states only)."""
    mask = np.arange(p.unary.shape[1])[None] < p.n_states[:, None]
    um = np.where(mask, p.unary, np.nan)
    r = float(np.nansum(np.nanmax(um, axis=1) - np.nanmin(um, axis=1))) if p.n else 0.0
    if len(p.edges):
        K = p.unary.shape[1]
        m2 = mask[p.edges[:, 0], :, None] & mask[p.edges[:, 1], None, :]
        tm = np.where(m2, p.tables, np.nan).reshape(len(p.edges), K * K)
        r += float(np.nansum(np.nanmax(tm, axis=1) - np.nanmin(tm, axis=1)))
    return 1.0 + r


def penalised(
    p: PairwiseProblem, penalty: float | str = "auto"
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """``(unary, edges, tables, penalty)`` with the hard constraints as finite penalties."""
    if not p.has_hard:
        return p.unary, p.edges, p.tables, 0.0
    P = exact_penalty(p) if isinstance(penalty, str) and penalty == "auto" else float(penalty)
    if isinstance(penalty, str) and penalty != "auto":
        raise ValueError(f"penalty must be 'auto' or a positive number, got {penalty!r}")
    if not (np.isfinite(P) and P > 0):
        raise ValueError(f"penalty must be positive and finite, got {P}")
    unary = p.unary.copy()
    hv, hs = p.hard_vars, p.hard_states
    single = hv[:, 0] == hv[:, 1]
    np.add.at(unary, (hv[single, 0], hs[single, 0]), P)
    pr = ~single
    K = p.unary.shape[1]
    a, b, sa, sb = hv[pr, 0], hv[pr, 1], hs[pr, 0], hs[pr, 1]
    swap = a > b
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    sa, sb = np.where(swap, sb, sa), np.where(swap, sa, sb)
    extra = np.zeros((len(a), K, K))
    extra[np.arange(len(a)), sa, sb] = P
    edges = np.concatenate([p.edges, np.stack([a, b], 1)])
    tables = np.concatenate([p.tables, extra])
    return unary, edges, tables, P


def repair(
    p: PairwiseProblem,
    x: np.ndarray,
    unary: np.ndarray,
    edges: np.ndarray,
    tables: np.ndarray,
    sweeps: int = 50,
) -> np.ndarray:
    """Make ``x`` feasible by ICM on the penalised energy over the variables of broken
    constraints (and then everywhere); returns the repaired labelling (maybe still infeasible
    when no single-variable move helps: the caller decides what to do then)."""
    from .local_search import icm_arrays

    x = np.asarray(x, dtype=np.int64).copy()
    if not p.has_hard:
        return x
    for _ in range(sweeps):
        bad = p.violations(x)
        if not bad.any():
            break
        active = np.zeros(p.n, dtype=bool)
        active[p.hard_vars[bad].ravel()] = True
        x2 = icm_arrays(unary, edges, tables, x, p.n_states, active=active, max_sweeps=1)
        if np.array_equal(x2, x):
            x2 = icm_arrays(unary, edges, tables, x, p.n_states, max_sweeps=sweeps)
            x = x2
            break
        x = x2
    return x


def ensure_feasible(
    graph: CompiledGraph, p: PairwiseProblem, x, unary, edges, tables, seed: int = 0,
    time_limit: float | None = None,
):
    """Repair ``x`` (ICM on the penalised energy, then CP-SAT's nearest feasible labelling
    within ``time_limit`` seconds, default 10; skipped when it is <= 0).

    Returns ``(labels, infeasible)``; ``infeasible`` is True when CP-SAT proved that no
    labelling satisfies the hard constraints.
    """
    x = np.asarray(x, dtype=np.int64)
    if not p.has_hard:
        return x, False
    x = repair(p, x, unary, edges, tables)
    if bool(graph.is_feasible(x)):
        return x, False
    from .feasibility import RepairStatus
    from .feasibility import repair as cp_repair

    if time_limit is not None and time_limit <= 0:
        return x, False
    y, st = cp_repair(graph, x, seed=seed, time_limit=10.0 if time_limit is None else min(10.0, time_limit))
    return np.asarray(y, dtype=np.int64), st == RepairStatus.INFEASIBLE
