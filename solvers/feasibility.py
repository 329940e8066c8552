"""Feasibility of the hard constraints: the shared check every solver runs first, and repair.

:func:`check` is what :meth:`solvers.Solver.solve` runs before any solver: can the hard
constraints alone be met? Free when the graph has none; then a few obvious labelings (``init``,
the unary argmin, all zeros); only if none is feasible, a CP-SAT feasibility search (no
objective, two workers) within the time left. A conclusive answer is cached on the compiled graph, so
nested solves (``decompose``, ``hybrid``) and repeated calls pay once.

:func:`repair` keeps a feasible labeling as it is; otherwise it asks CP-SAT for the feasible
labeling closest in Hamming distance (a pure feasibility problem, fast for the sparse
constraints factor graphs carry) and says whether none exists.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from factors import CompiledGraph

__all__ = ["Feasibility", "FeasibilityStatus", "RepairStatus", "check", "repair"]


class FeasibilityStatus(str, enum.Enum):
    FEASIBLE = "FEASIBLE"  # some labeling satisfies every hard constraint (a witness is known)
    INFEASIBLE = "INFEASIBLE"  # proven: none does
    UNKNOWN = "UNKNOWN"  # the time ran out first


@dataclass(frozen=True)
class Feasibility:
    """Result of :func:`check`: the status and a feasible labeling (None without hard
    constraints, where every labeling is feasible, or when not FEASIBLE)."""

    status: FeasibilityStatus
    witness: np.ndarray | None = None
    method: str = ""


_CACHE_KEY = "_solvers_feasibility"


def check(
    graph: CompiledGraph, *, init=None, time_limit: float | None = None, seed: int = 0
) -> Feasibility:
    """Can the hard constraints of ``graph`` be met? (See the module docstring.)

    Examples
    --------
    >>> import factors
    >>> g = factors.FactorGraph(); v = g.add_variables(2)
    >>> g.add_forbidden([0], [[0]]); g.add_forbidden([0], [[1]])
    >>> check(g.compile()).status.value
    'INFEASIBLE'
    """
    if not graph.has_hard:
        return Feasibility(FeasibilityStatus.FEASIBLE, None, "no hard constraints")
    cached = graph.__dict__.get(_CACHE_KEY)
    if cached is not None:
        return cached
    cands = [] if init is None else [np.asarray(init, dtype=np.int64)]
    cands += [graph.unary_argmin(), np.zeros(graph.n_variables, np.int64)]
    ok = graph.is_feasible(np.stack(cands))
    if ok.any():
        res = Feasibility(FeasibilityStatus.FEASIBLE, cands[int(np.argmax(ok))].copy(), "trivial")
    else:
        res = _cpsat_feasible(graph, time_limit, seed)
    if res.status != FeasibilityStatus.UNKNOWN:
        graph.__dict__[_CACHE_KEY] = res  # frozen dataclass: the instance dict still caches
    return res


def _cpsat_feasible(graph: CompiledGraph, time_limit, seed) -> Feasibility:
    try:
        from ortools.sat.python import cp_model

        from .cpsat import CpModelBuilder
    except ImportError:  # pragma: no cover - ortools is a declared dependency
        return Feasibility(FeasibilityStatus.UNKNOWN, None, "ortools missing")
    if time_limit is not None and time_limit <= 0:
        return Feasibility(FeasibilityStatus.UNKNOWN, None, "no time left")
    b = CpModelBuilder(graph, with_objective=False)
    s = cp_model.CpSolver()
    if time_limit is not None:
        s.parameters.max_time_in_seconds = float(time_limit)
    # two workers and no hint: measured on 1000 three-state variables with 7000 forbidden
    # pairs, one worker (with or without a hint) finds nothing in 5 s, two find a labeling in
    # 0.5 s (the second runs CP-SAT's feasibility-jump local search). Only reached when the
    # obvious labelings all break a constraint.
    s.parameters.num_workers = 2
    s.parameters.random_seed = int(seed)
    st = s.solve(b.model)
    if st in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        x = b.labels(s)
        if bool(graph.is_feasible(x)):
            return Feasibility(FeasibilityStatus.FEASIBLE, x, "cpsat")
        return Feasibility(FeasibilityStatus.UNKNOWN, None, "cpsat labeling not feasible")
    if st == cp_model.INFEASIBLE:
        return Feasibility(FeasibilityStatus.INFEASIBLE, None, "cpsat")
    return Feasibility(FeasibilityStatus.UNKNOWN, None, "cpsat time limit")


class RepairStatus(str, enum.Enum):
    FEASIBLE = "FEASIBLE"  # the returned labeling satisfies every hard constraint
    INFEASIBLE = "INFEASIBLE"  # proven: no labeling does
    UNKNOWN = "UNKNOWN"  # time ran out or CP-SAT is missing


def repair(
    graph: CompiledGraph, labels: np.ndarray, *, time_limit: float = 10.0, seed: int = 0
) -> tuple[np.ndarray, RepairStatus]:
    """A feasible labeling near ``labels`` (fewest changed variables), or why there is none.

    Parameters
    ----------
    graph : CompiledGraph
    labels : int array [n]
    time_limit : float
        Seconds for the CP-SAT feasibility search.
    seed : int

    Returns
    -------
    labels : int64 [n]
        Feasible when the status is FEASIBLE, else the input.
    status : RepairStatus
    """
    labels = np.asarray(labels, dtype=np.int64)
    if not graph.has_hard or bool(graph.is_feasible(labels)):
        return labels.copy(), RepairStatus.FEASIBLE
    try:
        from ortools.sat.python import cp_model

        from .cpsat import CpModelBuilder
    except ImportError:  # pragma: no cover - ortools is a declared dependency
        return labels.copy(), RepairStatus.UNKNOWN
    b = CpModelBuilder(graph, with_objective=False)
    b.add_hint(labels)
    changed = []
    for v in range(graph.n_variables):
        lit = b.lit(v, int(labels[v]))
        if not isinstance(lit, (bool, np.bool_)):
            changed.append(lit.Not())
    if changed:
        b.model.minimize(sum(changed))
    s = cp_model.CpSolver()
    s.parameters.max_time_in_seconds = float(time_limit)
    s.parameters.num_workers = 1
    s.parameters.random_seed = int(seed)
    st = s.solve(b.model)
    if st in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        return b.labels(s), RepairStatus.FEASIBLE
    if st == cp_model.INFEASIBLE:
        return labels.copy(), RepairStatus.INFEASIBLE
    return labels.copy(), RepairStatus.UNKNOWN
