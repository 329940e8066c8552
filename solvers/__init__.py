"""MAP solvers for :mod:`factors` graphs behind one protocol.

``solvers.solve(graph, "cpsat", time_limit=10)`` returns a :class:`SolveResult`;
``solvers.available()`` lists the solvers usable here. Solvers register themselves with the
:func:`register` decorator when their module is imported; this package imports the built-in
ones. Optional back-ends report themselves unavailable instead of failing at import.
"""

from .base import (
    OPTIMALITY_ABS_TOL,
    OPTIMALITY_REL_TOL,
    Outcome,
    Run,
    Solver,
    SolveResult,
    SolverUnavailable,
    Status,
    StopReason,
    TracePoint,
    UnsupportedGraph,
    available,
    get,
    optimality_tolerance,
    register,
    registered,
    solve,
)
from .quantize import Quantized, quantize

# built-in solvers register on import
from . import bruteforce, cpsat, icm, milp  # noqa: E402,F401  isort: skip
# round two (QPBO family, message passing, hybrids, adapters); added by the round-two engineer
from . import adapters, bp, decompose, elimination, hybrid, local_search, qpbo, trws  # noqa: E402,F401  isort: skip
# round three (issue 19): MPLP over factors of any arity
from . import mplp  # noqa: E402,F401  isort: skip

__all__ = [
    "OPTIMALITY_ABS_TOL",
    "OPTIMALITY_REL_TOL",
    "Outcome",
    "Quantized",
    "Run",
    "SolveResult",
    "Solver",
    "SolverUnavailable",
    "Status",
    "StopReason",
    "TracePoint",
    "UnsupportedGraph",
    "available",
    "get",
    "optimality_tolerance",
    "quantize",
    "register",
    "registered",
    "solve",
]
