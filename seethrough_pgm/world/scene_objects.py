"""The objects of one scene as the measures see them: ground-aligned 3D boxes, azimuths, classes.

The record the scene measures (:mod:`seethrough_pgm.evaluation.metrics`) compare, and that a
mockup (:meth:`seethrough_pgm.world.mockup.SceneMockup.scene_objects`) and the pictures
(:mod:`seethrough_pgm.world.visualize`) produce; it lives in the world layer so that they need
nothing above it. ``seethrough_pgm.evaluation.SceneObjects`` is the same class.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from seethrough_pgm.world.boxes import box_from_points

__all__ = ["SceneObjects"]


@dataclass(frozen=True)
class SceneObjects:
    """Objects of one scene for evaluation: boxes [N, 7] (see ``boxes``), azimuths [N], classes."""

    boxes: np.ndarray
    yaw: np.ndarray
    classes: tuple[str, ...]

    def __post_init__(self) -> None:
        b = np.asarray(self.boxes, float).reshape(-1, 7)
        y = np.asarray(self.yaw, float).reshape(-1)
        if len(b) != len(y) or len(b) != len(self.classes):
            raise ValueError(
                f"SceneObjects: {len(b)} boxes, {len(y)} yaws and {len(self.classes)} classes differ"
            )
        object.__setattr__(self, "boxes", b)
        object.__setattr__(self, "yaw", y)
        object.__setattr__(self, "classes", tuple(self.classes))

    def __len__(self) -> int:
        return len(self.yaw)

    @classmethod
    def from_scene(cls, scene, classes: Sequence[str] | None = None) -> SceneObjects:
        """From a ``schema.Scene`` / ``Mockup`` (boxes from ``SceneObject.box3d``), optionally
        keeping only ``classes``; mockups from ``mockup.SceneMockup`` use their own boxes."""
        if hasattr(scene, "scene_objects"):
            so = scene.scene_objects()
            return so if classes is None else so._keep(classes)
        objs = [o for o in scene.objects if classes is None or o.cls in classes]
        if not objs:
            return cls(np.zeros((0, 7)), np.zeros(0), ())
        yaw = np.array([o.pose.theta for o in objs])
        boxes = box_from_points(np.stack([o.box3d() for o in objs]), yaw)
        return cls(boxes, yaw, tuple(o.cls for o in objs))

    def _keep(self, classes: Sequence[str]) -> SceneObjects:
        keep = np.array([c in classes for c in self.classes], bool)
        return SceneObjects(self.boxes[keep], self.yaw[keep], tuple(np.array(self.classes, object)[keep]))

    def of_class(self, name: str) -> SceneObjects:
        return self._keep((name,))
