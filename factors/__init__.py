"""Generic discrete factor graphs (energies, minimised). Knows nothing of chairs or images.

Build a :class:`FactorGraph` with batched array adders or :mod:`factors.factor` objects, then
``compile()`` it into read-only arrays that solvers read. ``energy(labels)`` is vectorised over
batches and is ``inf`` for labelings that break a hard constraint.
"""

from .convert import (
    DEFAULT_EPS,
    energies_from_log_potentials,
    energies_from_probabilities,
    neg_logit,
    probabilities_from_energies,
)
from .density import DensityEnergies, add_density_pairwise, density_energies, estimate_log_peak
from .errors import FactorError, FileFormatError
from .factor import (
    AtMostOne,
    Factor,
    ForbiddenAssignments,
    HardConstraint,
    MutualExclusion,
    Pairwise,
    TableFactor,
    Unary,
)
from .graph import CompiledGraph, FactorGraph, TableGroup
from .interop import from_pgmpy, labels_from_pgmpy, labels_to_pgmpy, to_networkx, to_pgmpy
from .tables import (
    DistanceTables,
    Potts,
    SparsePairwise,
    SparseTables,
    TruncatedLinear,
    TruncatedQuadratic,
    distance_messages,
)
from .uai import bayes_tables, potential_tables, read_uai, write_uai

__all__ = [
    "bayes_tables",
    "DEFAULT_EPS",
    "AtMostOne",
    "CompiledGraph",
    "DensityEnergies",
    "DistanceTables",
    "Potts",
    "SparsePairwise",
    "SparseTables",
    "TruncatedLinear",
    "TruncatedQuadratic",
    "distance_messages",
    "Factor",
    "FactorError",
    "FactorGraph",
    "FileFormatError",
    "ForbiddenAssignments",
    "HardConstraint",
    "MutualExclusion",
    "Pairwise",
    "TableFactor",
    "TableGroup",
    "Unary",
    "add_density_pairwise",
    "density_energies",
    "estimate_log_peak",
    "from_pgmpy",
    "labels_from_pgmpy",
    "labels_to_pgmpy",
    "potential_tables",
    "read_uai",
    "to_networkx",
    "to_pgmpy",
    "write_uai",
    "energies_from_log_potentials",
    "energies_from_probabilities",
    "neg_logit",
    "probabilities_from_energies",
]
