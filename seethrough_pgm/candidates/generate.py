"""The candidate stage's entry point: pair proposals, refinement, filter, merge, cap."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from seethrough_pgm.candidates.config import CandidateConfig
from seethrough_pgm.candidates.proposals import _class_peaks, heatmaps_from_peaks, propose_pairs
from seethrough_pgm.candidates.record import Candidates
from seethrough_pgm.candidates.refine import _check_heatmaps, refine_candidates
from seethrough_pgm.keypoints import Heatmaps

if TYPE_CHECKING:  # pragma: no cover
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.world.camera import Camera

__all__ = ["generate_candidates"]

#: The default configuration (the functions' default argument).
_DEFAULTS = CandidateConfig()


def generate_candidates(
    obj: ObjectClass,
    camera: Camera,
    peaks: Sequence[np.ndarray] | Mapping[str, np.ndarray],
    heatmaps: Heatmaps | None = None,
    config: CandidateConfig = _DEFAULTS,
    *,
    sigma: float = 3.0,
) -> Candidates:
    """Candidates of class ``obj`` in one image: pair proposals, refinement, filter, merge, cap.

    Parameters
    ----------
    obj : ObjectClass
        The class (template, keypoint names, detector channels).
    camera : Camera
        The image's camera.
    peaks : sequence of ndarray [n_i, 3] or mapping name -> ndarray
        Detected keypoints ``(x, y, score)`` in image pixels: as returned by
        :func:`seethrough_pgm.keypoints.peaks` (one list per heatmap channel), one list per
        class keypoint, or a dict keyed by keypoint name. Ungrouped: nothing says which object
        a peak came from.
    heatmaps : Heatmaps, optional
        Soft maps for the refinement. Default: rendered from ``peaks`` with ``sigma`` pixels.
    config : CandidateConfig
    sigma : float
        Gaussian sigma (image pixels) of maps rendered from peaks.

    Returns
    -------
    Candidates
        At most ``config.max_candidates``, sorted by ``L`` (best first). No keypoints, a single
        keypoint type, or a camera whose rays miss the floor give an empty result.
    """
    if heatmaps is None:
        pk = _class_peaks(obj, peaks, None, config.max_peaks)
        heatmaps = heatmaps_from_peaks(pk, obj.channels, camera.size, sigma=sigma)
    else:
        _check_heatmaps(obj, heatmaps)
        if tuple(heatmaps.image_size) != camera.size:
            raise ValueError(f"heatmaps are for an image of {heatmaps.image_size}, the camera's is {camera.size}")
    props = propose_pairs(obj, camera, peaks, config, heatmaps)
    pk = _class_peaks(obj, peaks, heatmaps, config.max_peaks) if config.cap_explain_px is not None else None
    return refine_candidates(obj, camera, heatmaps, props, config, peaks=pk)

