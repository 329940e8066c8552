"""Evaluation: the paper's scene measures on ground-aligned 3D boxes, and the study above them.

Two layers live here. The scoring layer, below the baselines (which score exemplars with it):
``metrics`` (Loc, LocAng, AngDiff, AvgMaxIoU as precision / recall / F1 pooled over scenes and
occlusion bins) and ``measures`` (the per-object table of the study). Above the pipeline and the
baselines: ``study`` (run methods over a dataset, cache, score), ``report``, ``tuning`` and
``distributed``; import those modules directly. This package's names are the scoring layer's
and the box geometry's (:mod:`seethrough_pgm.world.boxes`, formerly ``evaluation.boxes``), so
importing it loads nothing above the scoring layer. See ``docs/evaluation.md``.
"""

from seethrough_pgm.evaluation.metrics import (
    ANGLE_PERIOD,
    TAU_J,
    TAU_THETA_DEG,
    Accumulator,
    SceneObjects,
    angle_difference,
    correspondences,
    scene_measures,
)
from seethrough_pgm.world.boxes import (
    BOX_FIELDS,
    box_corners_xz,
    box_from_points,
    box_volume,
    intersection_volume,
    iou3d,
    overlap_fraction,
)

__all__ = [
    "ANGLE_PERIOD",
    "BOX_FIELDS",
    "TAU_J",
    "TAU_THETA_DEG",
    "Accumulator",
    "SceneObjects",
    "angle_difference",
    "box_corners_xz",
    "box_from_points",
    "box_volume",
    "correspondences",
    "intersection_volume",
    "iou3d",
    "overlap_fraction",
    "scene_measures",
]
