"""Camera from a single image: Manhattan vanishing points (a variant of Hedau et al. 2009).

The pipeline, as the paper's camera step needs it (rotation with respect to the ground plane,
focal length, camera at eye height above the world origin):

1. **Line segments** (:func:`detect_segments`): Canny edge pixels grouped into connected
   regions of similar gradient orientation over two staggered orientation partitions (Burns'
   line extractor, with his per-pixel vote between the partitions), each region fitted by
   principal axes; long thin regions are segments. Deterministic, vectorised, sub-pixel.
2. **Vanishing points** (:func:`estimate_camera`): RANSAC over Manhattan frames with the
   orthogonality constraint. Minimal samples are *4 lines* (two vanishing points; their
   orthogonality fixes the focal length) and *3 lines* at focal lengths from a grid (covers a
   vanishing point at infinity, which leaves the focal undetermined). Hypotheses are scored
   by length-weighted truncated-quadratic consistency (MSAC), all at once in NumPy.
3. **Refinement (EM)**: alternate assigning each segment to its nearest vanishing direction
   and a robust least-squares fit of the rotation and log-focal (principal point at the
   image centre) with a weak log-normal prior on the focal around the default field of view.
4. **Camera**: the frame direction nearest the image vertical is world up; pitch and roll
   follow from it, yaw is 0 (the camera looks along world +z, as :meth:`Camera.look`), the
   centre sits ``height_m`` above the world origin.
5. **Uncertainty, confidence and fallback**: the Gauss-Newton covariance gives standard
   deviations of pitch, roll and log-focal. A focal the vanishing points do not determine
   (posterior std above ``max_focal_rel_std``) is replaced by the default field of view; an
   estimate with too few segments, too little Manhattan support or an undetermined pitch or
   roll falls back to a level camera with the default field of view. Each case issues a
   :class:`CameraEstimationWarning` saying so and is recorded on the result.

The steps live in submodules: ``segments`` (1), ``vanishing`` (2-3, the geometry, RANSAC and
refinement), ``estimate`` (4-5, :func:`estimate_camera`), ``result`` (:class:`CameraEstimate`,
:class:`CameraEstimationWarning`) and ``figure`` (:func:`plot_estimate`); every name of them,
private ones included, is importable from this package as from the module it was.
"""

from __future__ import annotations

# the old module's private names come along, for users' scripts and tests
from seethrough_pgm.camera_estimation.estimate import estimate_camera  # noqa: F401
from seethrough_pgm.camera_estimation.figure import _COLOURS, plot_estimate  # noqa: F401
from seethrough_pgm.camera_estimation.result import (  # noqa: F401
    DEFAULT_FALLBACK_FOV_DEG,
    LENGTH_POWER,
    OUTLIER,
    CameraEstimate,
    CameraEstimationWarning,
)
from seethrough_pgm.camera_estimation.segments import _to_gray, detect_segments  # noqa: F401
from seethrough_pgm.camera_estimation.vanishing import (  # noqa: F401
    _assign,
    _distinct_modes,
    _focal_from_fov,
    _homog_lines,
    _horizon,
    _hypotheses,
    _params_to,
    _pitch_roll,
    _posterior_std,
    _prepare,
    _prior_factor,
    _refine,
    _residuals,
    _score,
    _Segs,
    _unit,
    _up_index,
    _up_vector,
    _vps,
)

__all__ = [
    "CameraEstimate",
    "CameraEstimationWarning",
    "DEFAULT_FALLBACK_FOV_DEG",
    "detect_segments",
    "estimate_camera",
    "plot_estimate",
]
