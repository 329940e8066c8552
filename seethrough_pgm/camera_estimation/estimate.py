""":func:`estimate_camera`: the camera of one image from its vanishing points.

Part of :mod:`seethrough_pgm.camera_estimation` (which re-exports its names).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
from scipy.special import erf

from seethrough_pgm.camera_estimation.result import (
    DEFAULT_FALLBACK_FOV_DEG,
    OUTLIER,
    CameraEstimate,
    CameraEstimationWarning,
)
from seethrough_pgm.camera_estimation.segments import _to_gray, detect_segments
from seethrough_pgm.camera_estimation.vanishing import (
    _distinct_modes,
    _focal_from_fov,
    _horizon,
    _hypotheses,
    _pitch_roll,
    _posterior_std,
    _prepare,
    _prior_factor,
    _refine,
    _score,
    _up_index,
    _up_vector,
    _vps,
)
from seethrough_pgm.world.camera import DEFAULT_EYE_HEIGHT, Camera


def estimate_camera(
    image: Any,
    *,
    K: np.ndarray | None = None,
    height_m: float = DEFAULT_EYE_HEIGHT,
    fov_deg: float = DEFAULT_FALLBACK_FOV_DEG,
    fov_range_deg: tuple[float, float] = (20.0, 120.0),
    segments: np.ndarray | None = None,
    min_segments: int = 8,
    min_support: int = 3,
    min_support_length: float = 0.4,
    max_angle_std_deg: float = 6.0,
    min_confidence: float = 0.15,
    max_focal_rel_std: float = 0.25,
    inlier_deg: float = 3.0,
    n_hypotheses: int = 3000,
    n_modes: int = 4,
    orientation_prior: tuple[float, float, float] | None = None,
    seed: int = 0,
    warn: bool = True,
) -> CameraEstimate:
    """Estimate the camera of one indoor image from its Manhattan vanishing points.

    Parameters
    ----------
    image : array (H, W) or (H, W, 3|4), PIL image or path
        The photo (uint8 / uint16, or float in [0, 1]).
    K : array [3, 3], optional
        Known intrinsics (e.g. ``cam_K.txt``): then only the rotation is estimated.
    height_m : float
        Eye height of the camera above the world origin (the paper: 1.8 m).
    fov_deg : float
        Horizontal field of view used when the focal length cannot be estimated, and the
        centre of the weak log-normal prior on the focal (std 0.5 in log-focal).
    fov_range_deg : (float, float)
        Horizontal fields of view considered by the focal hypotheses.
    segments : array [N, 4], optional
        Pre-detected segments ``(x1, y1, x2, y2)`` in pixels; default :func:`detect_segments`.
    min_segments : int
        Fewer segments than this give the fallback.
    min_support : int
        Segments needed on each of at least two vanishing directions, else fallback.
    min_support_length : float
        Total length of the segments on the vanishing directions needed, as a multiple of
        ``width + height``, else fallback (white noise reaches about 0.2, rendered rooms 0.7+).
    max_angle_std_deg : float
        Posterior std of pitch or roll above this gives the fallback.
    min_confidence : float
        An estimate with a lower confidence gives the fallback (random texture and noise
        reach about 0.1-0.2; rendered rooms rarely fall below 0.2).
    max_focal_rel_std : float
        Posterior relative std of the focal above this: the focal from ``fov_deg`` is used.
    inlier_deg : float
        Largest angle (degrees) between a segment and the line to its vanishing point.
    n_hypotheses : int
        RANSAC hypotheses (about two thirds from 4-line samples).
    n_modes : int
        Distinct best hypotheses (different up vector or focal) refined; the best refined one
        wins, and how clearly it beats the others enters the confidence.
    orientation_prior : (pitch mean, pitch sd, roll sd) in degrees, or None
        Gaussian prior on the camera's pitch and roll that weighs the frame hypotheses'
        scores (which frame wins), not the final fit. Off by default: the score has a flat
        pitch-focal ridge and on the rendered benchmark the prior slid estimates along it
        (worse medians); useful where the camera is known to be near upright, e.g.
        ``(15, 1e6, 8)`` for a roll prior only.
    seed : int
        Seed of the RANSAC sampling: same seed, same estimate.
    warn : bool
        Issue :class:`CameraEstimationWarning` for defaults (they are recorded either way).

    Returns
    -------
    CameraEstimate
        ``.camera`` is a :class:`~seethrough_pgm.world.camera.Camera` ready for the pipeline.

    Examples
    --------
    >>> import warnings
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     est = estimate_camera(np.zeros((48, 64)))
    >>> est.fallback, est.pitch_deg, round(est.fov_deg, 1)
    (True, 0.0, 60.0)
    """
    g = _to_gray(image)
    H, W = g.shape
    if not (np.isfinite(height_m)):
        raise ValueError(f"height_m must be finite, got {height_m}")
    if not 0 < fov_deg < 180:  # NaN fails too
        raise ValueError(f"fov_deg must lie in (0, 180), got {fov_deg}")
    lo, hi = fov_range_deg
    if not 0 < lo < hi < 180:
        raise ValueError(f"fov_range_deg must satisfy 0 < lo < hi < 180, got {fov_range_deg}")
    f_default = _focal_from_fov(W, fov_deg)
    if K is not None:
        K = np.asarray(K, float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K must be a finite 3x3 intrinsics matrix with fx, fy > 0, got {K.tolist()}")
        cx, cy, fx, fy = K[0, 2], K[1, 2], K[0, 0], K[1, 1]
    else:
        cx, cy, fx, fy = (W - 1) / 2.0, (H - 1) / 2.0, None, None
    aspect = 1.0 if fy is None else fx / fy
    S = max(W, H) / 2.0

    if segments is None:
        segs = detect_segments(g)
    else:
        segs = np.asarray(segments, float).reshape(-1, 4)
        if not np.all(np.isfinite(segs)):
            raise ValueError("segments contain non-finite coordinates")
    segs = segs[np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]) > 1e-6]
    segs = segs[np.argsort(-np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]),
                           kind="stable")][:400]
    notes: list[str] = []

    def fallback(reason: str, labels: np.ndarray | None = None) -> CameraEstimate:
        Kd = K if K is not None else np.array(
            [[f_default, 0, cx], [0, f_default, cy], [0, 0, 1.0]])
        cam = Camera.from_intrinsics(Kd, W, H, pitch_deg=0.0, height_m=height_m)
        msg = ("camera estimation fell back to a level camera (pitch 0, roll 0) with "
               + ("the given K" if K is not None else f"a {fov_deg:g} deg horizontal field of view")
               + f": {reason}")
        notes[:] = [msg]  # supersedes an earlier focal default
        if warn:
            warnings.warn(msg, CameraEstimationWarning, stacklevel=3)
        return CameraEstimate(
            camera=cam, pitch_deg=0.0, roll_deg=0.0, focal=float(Kd[0, 0]),
            fov_deg=cam.fov_deg, confidence=0.0, fallback=True, focal_estimated=False,
            focal_source="given K" if K is not None else "default fov",
            warnings=tuple(notes), segments=segs,
            labels=np.full(len(segs), OUTLIER) if labels is None else labels,
            vanishing_points=np.full((3, 3), np.nan),
            horizon=_horizon(np.array([0.0, -1.0, 0.0]), Kd),
        )

    if len(segs) < min_segments:
        return fallback(f"too few line segments ({len(segs)} found, need {min_segments})")

    sigma0 = math.sin(math.radians(0.5))
    sg = _prepare(segs, cx, cy, S, aspect, sigma0, 1.0, math.sin(math.radians(inlier_deg)))
    rng = np.random.default_rng(seed)
    F_range = tuple((W / 2.0 / S) / math.tan(math.radians(a) / 2.0) for a in (hi, lo))
    F_prior = f_default / S
    F_fixed = None if K is None else fx / S
    F_grid = (W / 2.0 / S) / np.tan(np.radians(np.linspace(lo + 15, hi - 25, 5)) / 2.0)
    n4 = (2 * n_hypotheses) // 3
    Ms, Fs = _hypotheses(sg, rng, n4, n_hypotheses - n4, F_grid, F_range, F_fixed)
    if len(Ms) == 0:
        return fallback("no vanishing-point hypothesis from the segments")
    scores = _score(Ms, Fs, sg) * _prior_factor(Ms, orientation_prior)
    modes = _distinct_modes(Ms, Fs, scores, n_modes)

    fits = []
    for b in modes:
        M, F, labels, res = _refine(Ms[b], Fs[b], sg, F_fixed is not None,
                                    F_fixed or F_prior, 0.5, n_iter=5)
        sc = _score(M[None], np.array([F]), sg) * _prior_factor(M[None], orientation_prior)
        fits.append((float(sc[0]), M, F, labels, res))
    fits.sort(key=lambda t: -t[0])
    score, M, F, labels, res = fits[0]
    # Ambiguity: the best refined rival whose up vector or focal differs.
    up0 = _up_vector(M)
    rival = max((t[0] for t in fits[1:]
                 if math.degrees(math.acos(min(1.0, abs(float(up0 @ _up_vector(t[1])))))) > 2.0
                 or abs(math.log(t[2] / F)) > 0.1), default=0.0)
    distinct = float(np.clip((score - rival) / (0.1 * score), 0.0, 1.0)) if score > 0 else 0.0

    # Canonical order: vertical first, then the horizontals by support.
    k_up = _up_index(M)
    support = np.array([sg.length[labels == k].sum() for k in range(3)])
    counts = np.array([(labels == k).sum() for k in range(3)])
    others = sorted((k for k in range(3) if k != k_up), key=lambda k: -support[k])
    order = [k_up, *others]
    remap = np.full(4, OUTLIER)
    for new, old in enumerate(order):
        remap[old] = new
    labels = remap[labels]
    counts = counts[order]
    M = M[:, order]
    if np.linalg.det(M) < 0:
        M[:, 2] = -M[:, 2]
    if (counts >= min_support).sum() < 2:
        return fallback(
            f"too little Manhattan structure (segments per direction {counts.tolist()}, need "
            f">= {min_support} on two directions)", labels)
    inlier_len = float(sg.length[labels >= 0].sum())
    if inlier_len < min_support_length * (W + H):
        return fallback(
            f"too little Manhattan structure ({inlier_len:.0f} px of segments on the vanishing "
            f"directions, need {min_support_length:g} * (width + height) = "
            f"{min_support_length * (W + H):.0f} px)", labels)

    focal_estimated = F_fixed is None
    s_p, s_r, s_logf = _posterior_std(res, M, F, not focal_estimated)
    if focal_estimated and not s_logf <= max_focal_rel_std:
        msg = (f"focal length not determined by the vanishing points (relative std {s_logf:.2f} "
               f"> {max_focal_rel_std:g}, e.g. a vanishing point near infinity); using the "
               f"default {fov_deg:g} deg horizontal field of view")
        notes.append(msg)  # issued on success only: a later fallback supersedes it
        M, F, labels2, res = _refine(M, F_prior, sg, True, F_prior, 0.5, n_iter=5)
        labels = labels2  # _refine keeps M's (canonical) column order
        focal_estimated = False
        s_p, s_r, _ = _posterior_std(res, M, F, True)
        s_logf = 0.0
    if not (s_p <= max_angle_std_deg and s_r <= max_angle_std_deg):
        return fallback(f"pitch/roll not determined (std {s_p:.1f} / {s_r:.1f} deg > "
                        f"{max_angle_std_deg:g})", labels)
    sel = labels >= 0
    frac = float(sg.length[sel].sum() / sg.length.sum())
    conf = float(erf(2.0 / (math.sqrt(2) * max(s_p, 1e-9)))
                 * erf(2.0 / (math.sqrt(2) * max(s_r, 1e-9)))
                 * min(1.0, frac / 0.3) * (0.5 + 0.5 * distinct))
    if conf < min_confidence:
        return fallback(f"too little evidence (confidence {conf:.2f} < {min_confidence:g}; "
                        f"{100 * frac:.0f} % of the segment length on the vanishing directions)",
                        labels)

    up = _up_vector(M)
    pitch, roll = _pitch_roll(up)
    f_px = F * S
    Kp = K if K is not None else np.array([[f_px, 0, cx], [0, f_px, cy], [0, 0, 1.0]])
    cam = Camera.from_intrinsics(Kp, W, H, pitch_deg=pitch, roll_deg=roll, height_m=height_m)
    # Vanishing points in pixels.
    Kn = np.array([[S, 0, cx], [0, S / aspect, cy], [0, 0, 1.0]])
    V = _vps(M, F) @ Kn.T
    V = V / np.linalg.norm(V, axis=-1, keepdims=True)
    # Room yaw: azimuth of the best-supported horizontal direction in the world frame.
    cnt = np.array([(labels == k).sum() for k in range(3)])
    room_yaw = float("nan")
    kh = 1 if cnt[1] >= cnt[2] else 2
    if cnt[kh] >= min_support:
        dw = cam.R.T @ M[:, kh]
        az = math.degrees(math.atan2(dw[0], dw[2]))
        room_yaw = float(-((45.0 - az) % 90.0) + 45.0)
    if warn:
        for msg in notes:
            warnings.warn(msg, CameraEstimationWarning, stacklevel=2)
    return CameraEstimate(
        camera=cam, pitch_deg=float(pitch), roll_deg=float(roll), focal=float(Kp[0, 0]),
        fov_deg=cam.fov_deg, confidence=conf, fallback=False, focal_estimated=focal_estimated,
        focal_source=("vanishing points" if focal_estimated
                      else "given K" if K is not None else "default fov"),
        warnings=tuple(notes), segments=segs, labels=labels, vanishing_points=V,
        horizon=_horizon(up, Kp), pitch_std_deg=s_p, roll_std_deg=s_r,
        focal_rel_std=float(s_logf), room_yaw_deg=room_yaw,
    )
