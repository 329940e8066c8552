"""The result of :func:`~seethrough_pgm.camera_estimation.estimate_camera` and its warning.

Part of :mod:`seethrough_pgm.camera_estimation` (which re-exports its names).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from seethrough_pgm.world.camera import DEFAULT_FOV_DEG, Camera

#: Horizontal field of view used where the image does not determine the focal length.
DEFAULT_FALLBACK_FOV_DEG = DEFAULT_FOV_DEG

#: Score weight of a segment is its length to this power (long room edges outweigh clutter).
LENGTH_POWER = 1.0

#: Label of segments assigned to no vanishing direction.
OUTLIER = -1


class CameraEstimationWarning(UserWarning):
    """The estimate used a default (focal length or a whole level camera) instead of the image."""


@dataclass(frozen=True, eq=False)
class CameraEstimate:
    """A camera estimated from one image.

    Attributes
    ----------
    camera : Camera
        The estimate: intrinsics with the principal point at the image centre, rotation with
        world up from the vertical vanishing direction, centre ``height_m`` above the origin.
    pitch_deg, roll_deg : float
        Orientation in :meth:`Camera.look`'s senses (pitch positive looking down).
    focal : float
        Focal length in pixels.
    fov_deg : float
        Horizontal field of view in degrees.
    confidence : float
        In [0, 1]: under the fitted model, the probability that pitch and roll are both
        within 2 degrees, times a Manhattan-support factor (share of segment length explained,
        saturating at 30 %) and a distinctness factor (0.5 where a rival frame scores as well,
        1 where it scores 10 % less); 0 for a fallback.
    fallback : bool
        True when the whole camera is the default (level, default field of view).
    focal_estimated : bool
        True when the focal length came from the vanishing points (False: given ``K``, the
        default field of view, or a fallback).
    focal_source : str
        ``"vanishing points"``, ``"given K"`` or ``"default fov"``.
    warnings : tuple of str
        What was defaulted and why (the same text as the issued warnings).
    segments : array [N, 4]
        Detected segments ``(x1, y1, x2, y2)`` in pixels.
    labels : array [N] of int
        Vanishing direction per segment: 0 vertical, 1 and 2 horizontal, -1 none.
    vanishing_points : array [3, 3]
        Homogeneous pixel coordinates of the three vanishing points (vertical first), unit
        norm; a third coordinate near 0 is a point at infinity. NaN for a fallback.
    horizon : array [3]
        The horizon line ``a*u + b*v + c = 0`` in pixels (``a**2 + b**2 = 1``).
    pitch_std_deg, roll_std_deg, focal_rel_std : float
        Posterior standard deviations (NaN for a fallback; focal 0 when not estimated).
    room_yaw_deg : float
        Azimuth in (-45, 45] of the room's horizontal Manhattan axes in the camera's world
        frame (NaN where no horizontal direction has support).
    """

    camera: Camera
    pitch_deg: float
    roll_deg: float
    focal: float
    fov_deg: float
    confidence: float
    fallback: bool
    focal_estimated: bool
    focal_source: str
    warnings: tuple[str, ...]
    segments: np.ndarray = field(repr=False)
    labels: np.ndarray = field(repr=False)
    vanishing_points: np.ndarray = field(repr=False)
    horizon: np.ndarray = field(repr=False)
    pitch_std_deg: float = float("nan")
    roll_std_deg: float = float("nan")
    focal_rel_std: float = float("nan")
    room_yaw_deg: float = float("nan")

    def summary(self) -> dict[str, Any]:
        """JSON-ready numbers of the estimate (everything except the camera and the arrays)."""
        counts = np.bincount(self.labels + 1, minlength=4) if self.labels.size else np.zeros(4)
        return {
            "pitch_deg": self.pitch_deg,
            "roll_deg": self.roll_deg,
            "focal": self.focal,
            "fov_deg": self.fov_deg,
            "confidence": self.confidence,
            "fallback": self.fallback,
            "focal_estimated": self.focal_estimated,
            "focal_source": self.focal_source,
            "pitch_std_deg": self.pitch_std_deg,
            "roll_std_deg": self.roll_std_deg,
            "focal_rel_std": self.focal_rel_std,
            "room_yaw_deg": self.room_yaw_deg,
            "n_segments": int(len(self.segments)),
            "n_segments_per_direction": [int(c) for c in counts[1:]],
            "warnings": list(self.warnings),
        }
