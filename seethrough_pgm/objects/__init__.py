"""Object classes as data: procedural models, the deformable template, pair priors, ``ObjectClass``.

Layer 2 of :mod:`seethrough_pgm` (above :mod:`seethrough_pgm.world`; ``synth``, ``keypoints``
and everything after build on it, it imports none of them):

- :mod:`~seethrough_pgm.objects.models`: procedural 3D models with labelled keypoints
  (``"{cls}/{style}/{seed}"`` ids), drawn with :mod:`~seethrough_pgm.objects.mesh` by
  :mod:`~seethrough_pgm.objects.chairs`, :mod:`~seethrough_pgm.objects.furniture` and
  :mod:`~seethrough_pgm.objects.clutter`;
- :mod:`~seethrough_pgm.objects.template`: the PCA :class:`DeformableTemplate` and KeypointNet's chairs;
- :mod:`~seethrough_pgm.objects.prior`: the pair prior (:class:`PairPrior`, a GMM over relative poses);
- :mod:`~seethrough_pgm.objects.classes`: :class:`ObjectClass`, which bundles what is
  class-specific (keypoints, left/right and rotational symmetry, models, template, detector
  channels, pair priors), and the shipped classes' builders :func:`chair_class` and
  :func:`table_class`.

This package keeps the names of the old module ``seethrough_pgm.objects``; the old paths
``seethrough_pgm.template``, ``seethrough_pgm.prior`` and ``seethrough_pgm.synth.models`` are
aliases of the submodules.
"""

from seethrough_pgm.objects.classes import (
    AZIMUTH_SYMMETRY,
    CHAIR_KEYPOINTS,
    STANDARD_CHAIR_KEYPOINTS,
    TABLE_KEYPOINTS,
    TEMPLATE_VARIANCE,
    ObjectClass,
    chair_class,
    prior_path,
    procedural_models,
    symmetry_pairs,
    table_class,
    template_path,
)

__all__ = [
    "AZIMUTH_SYMMETRY",
    "ObjectClass",
    "CHAIR_KEYPOINTS",
    "TABLE_KEYPOINTS",
    "STANDARD_CHAIR_KEYPOINTS",
    "TEMPLATE_VARIANCE",
    "chair_class",
    "procedural_models",
    "table_class",
    "symmetry_pairs",
    "template_path",
    "prior_path",
]
