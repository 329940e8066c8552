"""Stage (i) of SeeThrough: keypoint maps from a CNN, and keypoint locations from the maps.

``keypoint_maps`` makes Gaussian maps (training targets, and the candidates' own maps);
``Heatmaps`` carries maps with their transform to image coordinates; ``peaks`` extracts
local maxima; ``KeypointDetector`` is the network (torch) and ``SimulatedDetector`` its
simulated counterpart: ``from seethrough_pgm.keypoints import KeypointDetector``.
"""

from __future__ import annotations

from .detector import KeypointDetector
from .maps import Heatmaps, keypoint_maps, stride_transform
from .peaks import peaks
from .simulated import SimulatedDetector

__all__ = [
    "Heatmaps",
    "KeypointDetector",
    "SimulatedDetector",
    "keypoint_maps",
    "peaks",
    "stride_transform",
]
