"""What the pipeline needs from a keypoint detector: :class:`Detector`, a ``typing.Protocol``.

A detector maps an image to keypoint maps (:class:`~seethrough_pgm.keypoints.Heatmaps`). Two
things are optional, each with one documented fallback:

- ``peaks(heatmaps, threshold=..., nms_radius=...)``: its own peak finder; without one the
  pipeline uses :func:`seethrough_pgm.keypoints.peaks` (threshold 0.3, NMS radius 8 px at a
  320 px wide image).
- the width of its responses, which the pipeline's unaries use for a candidate's own maps
  (:func:`detector_sigma`): ``sigma`` in image pixels (the simulated detector's and test
  stand-ins'), or else ``sigma_map`` in map pixels (the trained network's, from its training
  targets); a detector stating neither gets :data:`DEFAULT_SIGMA_MAP` map pixels.

The shipped detector is loaded only when one of these is needed: a pipeline fed heatmaps with
``sigma``, ``tau_m`` and ``nms_radius`` in its config never loads it.

>>> class Stub:
...     sigma = 3.0
...     def heatmaps(self, image): ...
>>> isinstance(Stub(), Detector), detector_sigma(Stub(), None)
(True, 3.0)
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from seethrough_pgm.keypoints.maps import Heatmaps

__all__ = ["DEFAULT_SIGMA_MAP", "Detector", "detector_sigma"]

#: Width (map pixels) of the responses of a detector that states neither ``sigma`` nor
#: ``sigma_map``.
DEFAULT_SIGMA_MAP = 1.0


@runtime_checkable
class Detector(Protocol):
    """A keypoint detector: ``heatmaps(image) -> Heatmaps`` (channels named by keypoint, with
    their classes where it serves several). Optional members: see the module docstring."""

    def heatmaps(self, image: Any) -> Heatmaps: ...


def detector_sigma(detector: Any, heatmaps: Heatmaps | None) -> float:
    """Gaussian sigma (image pixels) of ``detector``'s responses on ``heatmaps``.

    ``detector.sigma`` (image pixels) where it has one; else ``detector.sigma_map`` (map
    pixels) or :data:`DEFAULT_SIGMA_MAP`, divided by the maps' mean scale (map pixels per image
    pixel).
    """
    if hasattr(detector, "sigma"):
        return float(detector.sigma)
    s_map = float(getattr(detector, "sigma_map", DEFAULT_SIGMA_MAP))
    return s_map / (0.5 * (heatmaps.scale[0] + heatmaps.scale[1]))
