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
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage as ndi
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.special import erf

from seethrough_pgm.camera import DEFAULT_EYE_HEIGHT, DEFAULT_FOV_DEG, Camera

__all__ = [
    "CameraEstimate",
    "CameraEstimationWarning",
    "DEFAULT_FALLBACK_FOV_DEG",
    "detect_segments",
    "estimate_camera",
    "plot_estimate",
]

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


# ----------------------------------------------------------------------------- image input
def _to_gray(image: Any) -> np.ndarray:
    """Float gray image in [0, 1] from an array (H, W) / (H, W, 3|4), a PIL image or a path."""
    if isinstance(image, (str, Path)):
        from seethrough_pgm.images import read_image  # size caps, clear errors

        image = read_image(image)[0]
    elif not isinstance(image, np.ndarray):
        try:
            from PIL import Image

            if isinstance(image, Image.Image):
                image = np.asarray(image.convert("RGB"))
        except ImportError:  # pragma: no cover - pillow is a dependency
            pass
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = a[..., :3]
    elif a.ndim != 2:
        raise ValueError(f"image must have shape (H, W) or (H, W, 3|4), got {a.shape}")
    if a.shape[0] < 8 or a.shape[1] < 8:
        raise ValueError(f"image must be at least 8x8 pixels, got {a.shape[1]}x{a.shape[0]}")
    if a.dtype == np.uint8:
        a = a.astype(np.float64) / 255.0
    elif a.dtype == np.uint16:
        a = a.astype(np.float64) / 65535.0
    elif np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            raise ValueError("image has non-finite pixel values")
        if a.min() < 0 or a.max() > 1:
            raise ValueError(
                f"float image values must lie in [0, 1], got [{a.min():.3g}, {a.max():.3g}]"
            )
    else:
        raise ValueError(f"unsupported image dtype {a.dtype}")
    if a.ndim == 3:
        a = a @ np.array([0.2125, 0.7154, 0.0721])
    return a


# ----------------------------------------------------------------------------- segments
def detect_segments(
    image: Any,
    *,
    sigma: float = 1.5,
    low_threshold: float = 0.02,
    high_threshold: float = 0.05,
    min_length: float | None = None,
    max_width: float = 0.8,
    n_bins: int = 8,
    max_side: int = 800,
) -> np.ndarray:
    """Straight line segments of an image (Burns-style orientation regions on Canny edges).

    Parameters
    ----------
    image : array (H, W) or (H, W, 3|4), PIL image or path
        uint8 / uint16, or float in [0, 1].
    sigma : float
        Gaussian smoothing of the Canny detector, in pixels of the (possibly downscaled)
        working image.
    low_threshold, high_threshold : float
        Canny hysteresis thresholds on the Sobel gradient magnitude of the smoothed [0, 1]
        image (a unit step gives about 2).
    min_length : float, optional
        Shortest segment kept, in pixels of the input; default 1.75 % of the image diagonal
        (at least 6 px; 7 px at 320x240).
    max_width : float
        Largest standard deviation (px) of a region's pixels across its axis: straightness.
    n_bins : int
        Orientation bins over 180 degrees (gradient directions over 360 degrees use twice as
        many, so edges of opposite polarity stay apart; the second partition is offset by half
        a bin).
    max_side : int
        Images with a longer side are downscaled to it first (segments come back in the
        input's pixels).

    Returns
    -------
    array [N, 4]
        ``(x1, y1, x2, y2)`` per segment in pixels (pixel centres at integers), longest first.

    Examples
    --------
    >>> img = np.zeros((60, 80)); img[20:40, 10:70] = 1.0
    >>> segs = detect_segments(img)
    >>> len(segs) >= 2
    True
    """
    from skimage.feature import canny
    from skimage.measure import label
    from skimage.transform import rescale

    if n_bins < 2:
        raise ValueError(f"n_bins must be >= 2, got {n_bins}")
    if not 0 <= low_threshold <= high_threshold:
        raise ValueError(
            f"need 0 <= low_threshold <= high_threshold, got {low_threshold}, {high_threshold}"
        )
    g = _to_gray(image)
    H, W = g.shape
    scale = min(1.0, max_side / max(H, W))
    if scale < 1.0:
        g = rescale(g, scale, anti_aliasing=True)
    if min_length is None:
        min_length = max(6.0, 0.0175 * math.hypot(W, H))
    min_len_s = min_length * scale
    edges = canny(g, sigma=sigma, low_threshold=low_threshold, high_threshold=high_threshold)
    if edges.sum() < 2:
        return np.zeros((0, 4))
    gs = ndi.gaussian_filter(g, sigma)
    # Full-circle gradient direction (polarity kept): the two sides of a thin line stay apart.
    ang = np.arctan2(ndi.sobel(gs, 0), ndi.sobel(gs, 1)) % (2 * np.pi)
    ys, xs = np.nonzero(edges)
    a = ang[ys, xs]
    n_dir = 2 * n_bins
    bw = 2 * np.pi / n_dir

    labs, sizes = [], []
    for offset in (0.0, 0.5):
        b = np.zeros(g.shape, np.int32)
        b[ys, xs] = (np.floor(a / bw + offset).astype(np.int64) % n_dir) + 1
        lab = label(b, connectivity=2, background=0)[ys, xs]
        labs.append(lab)
        sizes.append(np.bincount(lab))
    # Burns' vote: each pixel backs the partition where its region is larger.
    n0, n1 = sizes[0][labs[0]], sizes[1][labs[1]]
    vote = [n0 >= n1, n1 > n0]

    segs, lengths = [], []
    for lab, size, v in zip(labs, sizes, vote, strict=True):
        support = np.bincount(lab, weights=v, minlength=len(size))
        keep_region = (support > 0.5 * size) & (size >= max(3, 0.7 * min_len_s))
        keep_region[0] = False
        sel = keep_region[lab]
        if not sel.any():
            continue
        # Compact region ids for the kept pixels.
        ids, inv = np.unique(lab[sel], return_inverse=True)
        x, y = xs[sel].astype(float), ys[sel].astype(float)
        cnt = np.bincount(inv).astype(float)
        mx, my = np.bincount(inv, x) / cnt, np.bincount(inv, y) / cnt
        dx, dy = x - mx[inv], y - my[inv]
        sxx = np.bincount(inv, dx * dx) / cnt
        syy = np.bincount(inv, dy * dy) / cnt
        sxy = np.bincount(inv, dx * dy) / cnt
        # Principal axes of the 2x2 covariance.
        tr, det = sxx + syy, sxx * syy - sxy**2
        disc = np.sqrt(np.maximum(tr**2 / 4 - det, 0.0))
        l1, l2 = tr / 2 + disc, np.maximum(tr / 2 - disc, 0.0)
        theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)
        ux, uy = np.cos(theta), np.sin(theta)
        t = dx * ux[inv] + dy * uy[inv]
        idx = np.arange(len(ids))
        tmin = ndi.minimum(t, inv, idx)
        tmax = ndi.maximum(t, inv, idx)
        length = tmax - tmin
        ok = (np.sqrt(l2) <= max_width) & (length >= min_len_s) & (l1 > 0)
        ok &= cnt >= 0.6 * length  # a region, not scattered pixels along a line
        p1 = np.stack([mx + tmin * ux, my + tmin * uy], -1)[ok]
        p2 = np.stack([mx + tmax * ux, my + tmax * uy], -1)[ok]
        segs.append(np.concatenate([p1, p2], -1))
        lengths.append(length[ok])
    if not segs:
        return np.zeros((0, 4))
    S = np.concatenate(segs)
    order = np.argsort(-np.concatenate(lengths), kind="stable")
    S = S[order]
    if scale < 1.0:
        S = (S + 0.5) / scale - 0.5
    return S


# ----------------------------------------------------------------------------- geometry
def _homog_lines(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    ones = np.ones(p.shape[:-1] + (1,))
    ln = np.cross(np.concatenate([p, ones], -1), np.concatenate([q, ones], -1))
    return ln / np.linalg.norm(ln[..., :2], axis=-1, keepdims=True)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def _residuals(V: np.ndarray, m: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Signed sine of the angle between segment directions and the lines to VPs.

    ``V [..., 3]`` homogeneous VPs (normalised coordinates), ``m, e [N, 2]`` midpoints and
    unit directions; result ``[..., N]``.
    """
    w = V[..., None, :2] - V[..., None, 2:3] * m  # direction midpoint -> VP (homogeneous)
    cross = e[:, 0] * w[..., 1] - e[:, 1] * w[..., 0]
    nrm = np.linalg.norm(w, axis=-1)
    return cross / np.maximum(nrm, 1e-12)


def _vps(M: np.ndarray, F: np.ndarray | float) -> np.ndarray:
    """VPs ``[..., 3(k), 3]`` of frame columns ``M [..., 3, 3]`` for focal ``F`` (normalised)."""
    F = np.asarray(F, float)[..., None, None]
    D = np.swapaxes(M, -1, -2)  # rows = directions
    return np.concatenate([D[..., :2] * F, D[..., 2:]], -1)


def _pitch_roll(up: np.ndarray) -> tuple[float, float]:
    """Pitch and roll (degrees) from world up in camera coordinates (Camera.look's senses)."""
    # For Camera.look, R @ e_y = (-sin r cos p, -cos r cos p, -sin p).
    pitch = math.degrees(math.asin(float(np.clip(-up[2], -1.0, 1.0))))
    roll = math.degrees(math.atan2(-up[0], -up[1]))
    return pitch, roll


def _up_index(M: np.ndarray) -> int:
    return int(np.argmax(np.abs(M[1])))


def _up_vector(M: np.ndarray) -> np.ndarray:
    k = _up_index(M)
    u = M[:, k]
    return -u if u[1] > 0 else u


# ----------------------------------------------------------------------------- estimation
@dataclass(frozen=True)
class _Segs:
    m: np.ndarray  # midpoints, normalised coordinates
    e: np.ndarray  # unit directions
    length: np.ndarray  # pixels
    tau: np.ndarray  # inlier threshold (sine)
    sigma: np.ndarray  # residual noise (sine)
    lines: np.ndarray  # homogeneous lines, normalised coordinates
    weight: np.ndarray  # score weight (length ** LENGTH_POWER)


def _prepare(segs_px: np.ndarray, cx: float, cy: float, S: float, aspect: float,
             sigma0: float, sigma_px: float, tau_max: float) -> _Segs:
    p = np.stack([(segs_px[:, 0] - cx) / S, (segs_px[:, 1] - cy) / S * aspect], -1)
    q = np.stack([(segs_px[:, 2] - cx) / S, (segs_px[:, 3] - cy) / S * aspect], -1)
    d = q - p
    length = np.hypot(segs_px[:, 2] - segs_px[:, 0], segs_px[:, 3] - segs_px[:, 1])
    sigma = np.sqrt(sigma0**2 + (2.0 * sigma_px / length) ** 2)
    tau = np.minimum(3.0 * sigma, tau_max)
    return _Segs(m=0.5 * (p + q), e=_unit(d), length=length, tau=tau, sigma=sigma,
                 lines=_homog_lines(p, q), weight=length**LENGTH_POWER)


def _hypotheses(sg: _Segs, rng: np.random.Generator, n4: int, n3: int,
                F_grid: np.ndarray, F_range: tuple[float, float],
                F_fixed: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Manhattan frames ``M [H, 3, 3]`` (columns = directions) and focals ``F [H]``."""
    N = len(sg.length)
    p = sg.weight / sg.weight.sum()
    Ms, Fs = [], []
    L = sg.lines
    if F_fixed is None and n4 > 0:
        idx = rng.choice(N, size=(n4, 4), p=p)
        v1 = np.cross(L[idx[:, 0]], L[idx[:, 1]])
        v2 = np.cross(L[idx[:, 2]], L[idx[:, 3]])
        with np.errstate(invalid="ignore", divide="ignore"):
            F2 = -(v1[:, 0] * v2[:, 0] + v1[:, 1] * v2[:, 1]) / (v1[:, 2] * v2[:, 2])
        ok = np.isfinite(F2) & (F2 > F_range[0] ** 2) & (F2 < F_range[1] ** 2)
        ok &= (idx[:, 0] != idx[:, 1]) & (idx[:, 2] != idx[:, 3])
        F = np.sqrt(np.where(ok, F2, 1.0))[ok]
        v1, v2 = v1[ok], v2[ok]
        d1 = _unit(np.concatenate([v1[:, :2] / F[:, None], v1[:, 2:]], -1))
        d2 = np.concatenate([v2[:, :2] / F[:, None], v2[:, 2:]], -1)
        d2 = _unit(d2 - (d2 * d1).sum(-1, keepdims=True) * d1)
        d3 = np.cross(d1, d2)
        Ms.append(np.stack([d1, d2, d3], -1))
        Fs.append(F)
    grid = np.array([F_fixed]) if F_fixed is not None else F_grid
    n_per = max(1, (n3 + (n4 if F_fixed is not None else 0)) // len(grid))
    for F in grid:
        idx = rng.choice(N, size=(n_per, 3), p=p)
        ok = (idx[:, 0] != idx[:, 1]) & (idx[:, 2] != idx[:, 0]) & (idx[:, 2] != idx[:, 1])
        idx = idx[ok]
        Kt = np.array([F, F, 1.0])
        v1 = np.cross(L[idx[:, 0]], L[idx[:, 1]])
        d1 = _unit(np.concatenate([v1[:, :2] / F, v1[:, 2:]], -1))
        n3v = _unit(L[idx[:, 2]] * Kt)  # interpretation-plane normal K^T l
        d2 = _unit(np.cross(d1, n3v))
        d3 = np.cross(d1, d2)
        M = np.stack([d1, d2, d3], -1)
        good = np.all(np.isfinite(M), axis=(1, 2))
        Ms.append(M[good])
        Fs.append(np.full(int(good.sum()), F))
    return np.concatenate(Ms), np.concatenate(Fs)


def _score(M: np.ndarray, F: np.ndarray, sg: _Segs, chunk: int = 256) -> np.ndarray:
    out = np.empty(len(M))
    for s in range(0, len(M), chunk):
        V = _vps(M[s : s + chunk], F[s : s + chunk])
        r = np.abs(_residuals(V, sg.m, sg.e))  # [h, 3, N]
        g = np.clip(1.0 - (r / sg.tau) ** 2, 0.0, None).max(axis=1)
        out[s : s + chunk] = g @ sg.weight
    return out


def _prior_factor(Ms: np.ndarray, prior: tuple[float, float, float] | None) -> np.ndarray:
    """Gaussian orientation prior ``(pitch mean, pitch sd, roll sd)`` (degrees) per frame."""
    if prior is None:
        return np.ones(len(Ms))
    mu, sd_p, sd_r = prior
    k = np.argmax(np.abs(Ms[:, 1, :]), axis=1)
    up = Ms[np.arange(len(Ms)), :, k]
    up = up * -np.sign(up[:, 1:2] + 1e-300)
    pitch = np.degrees(np.arcsin(np.clip(-up[:, 2], -1, 1)))
    roll = np.degrees(np.arctan2(-up[:, 0], -up[:, 1]))
    return np.exp(-0.5 * (((pitch - mu) / sd_p) ** 2 + (roll / sd_r) ** 2))


def _distinct_modes(Ms: np.ndarray, Fs: np.ndarray, scores: np.ndarray, n: int) -> list[int]:
    """Indices of the ``n`` best hypotheses with pairwise different up vectors or focals."""
    order = np.argsort(-scores, kind="stable")[: 50 * n]
    k = np.argmax(np.abs(Ms[order, 1, :]), axis=1)
    up = Ms[order, :, k]  # [h, 3]
    up = up * -np.sign(up[:, 1:2] + 1e-300)
    logf = np.log(Fs[order])
    cos_tol = math.cos(math.radians(2.0))
    chosen: list[int] = []
    for j in range(len(order)):
        if all(up[j] @ up[c] < cos_tol or abs(logf[j] - logf[c]) > 0.05 for c in chosen):
            chosen.append(j)
            if len(chosen) == n:
                break
    return [int(order[c]) for c in chosen]


def _assign(M: np.ndarray, F: float, sg: _Segs) -> tuple[np.ndarray, np.ndarray]:
    r = np.abs(_residuals(_vps(M, F), sg.m, sg.e))  # [3, N]
    k = np.argmin(r, axis=0)
    rk = r[k, np.arange(r.shape[1])]
    return np.where(rk < sg.tau, k, OUTLIER), rk


def _params_to(x: np.ndarray, M0: np.ndarray) -> tuple[np.ndarray, float]:
    return Rotation.from_rotvec(x[:3]).as_matrix() @ M0, math.exp(x[3])


def _refine(M0: np.ndarray, F0: float, sg: _Segs, fix_focal: bool, F_prior: float,
            prior_sigma: float, n_iter: int) -> tuple[np.ndarray, float, np.ndarray, Any]:
    M, F = M0, F0
    res = None
    labels, _ = _assign(M, F, sg)
    for _ in range(n_iter):
        sel = labels >= 0
        if sel.sum() < 4:
            break
        k = labels[sel]
        m, e, sig = sg.m[sel], sg.e[sel], sg.sigma[sel]
        Mref = M

        def fun(x, Mref=Mref, k=k, m=m, e=e, sig=sig):
            Mx, Fx = _params_to(x, Mref)
            V = _vps(Mx, Fx)  # [3, 3]
            w = V[k, :2] - V[k, 2:3] * m
            r = (e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0]) / np.maximum(
                np.linalg.norm(w, axis=-1), 1e-12)
            r = r / sig
            if fix_focal:
                return r
            return np.append(r, (x[3] - math.log(F_prior)) / prior_sigma)

        x0 = np.array([0.0, 0.0, 0.0, math.log(F)])
        if fix_focal:
            res = least_squares(lambda x3, f=fun, lf=x0[3]: f(np.append(x3, lf)), x0[:3],
                                loss="soft_l1", f_scale=2.0, method="trf")
            xs = np.append(res.x, x0[3])
        else:
            res = least_squares(fun, x0, loss="soft_l1", f_scale=2.0, method="trf")
            xs = res.x
        M, F = _params_to(xs, Mref)
        new_labels, _ = _assign(M, F, sg)
        if np.array_equal(new_labels, labels):
            labels = new_labels
            break
        labels = new_labels
    return M, F, labels, res


def _posterior_std(res: Any, M: np.ndarray, F: float, fix_focal: bool) -> tuple[float, float, float]:
    """Standard deviations of pitch, roll (degrees) and log-focal from the last fit."""
    if res is None:
        return float("nan"), float("nan"), float("nan")
    J = np.asarray(res.jac)
    n, npar = J.shape
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return float("inf"), float("inf"), float("inf")
    dof = max(1, n - npar)
    cov *= max(1.0, 2.0 * res.cost / dof)

    def angles(x):
        Mx = Rotation.from_rotvec(x[:3]).as_matrix() @ M
        up = Mx[:, _up_index(M)]
        up = -up if up[1] > 0 else up
        return np.array(_pitch_roll(up))

    eps = 1e-6
    G = np.zeros((2, npar))
    base = angles(np.zeros(3))
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = eps
        G[:, j] = (angles(dx) - base) / eps
    s = np.sqrt(np.maximum(np.diag(G @ cov @ G.T), 0.0))
    s_logf = 0.0 if fix_focal else float(math.sqrt(max(cov[3, 3], 0.0)))
    return float(s[0]), float(s[1]), s_logf


def _horizon(up: np.ndarray, K: np.ndarray) -> np.ndarray:
    ln = np.linalg.inv(K).T @ up  # points x with up . K^-1 x = 0
    return ln / np.linalg.norm(ln[:2])


def _focal_from_fov(width: int, fov_deg: float) -> float:
    if not 0 < fov_deg < 180:
        raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
    return (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)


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
        ``.camera`` is a :class:`~seethrough_pgm.camera.Camera` ready for the pipeline.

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


# ----------------------------------------------------------------------------- figure
_COLOURS = ("tab:blue", "tab:red", "tab:green")


def plot_estimate(image: Any, estimate: CameraEstimate, ax: Any = None, *,
                  title: str | None = None) -> Any:
    """Draw the image, its segments coloured by vanishing direction and the horizon line.

    Parameters
    ----------
    image : array or PIL image or path
        The image the estimate came from.
    estimate : CameraEstimate
        From :func:`estimate_camera`.
    ax : matplotlib Axes, optional
        Where to draw; default a new figure.
    title : str, optional
        Axes title; default the pitch, roll, field of view and confidence.

    Returns
    -------
    matplotlib Axes
        ``ax.figure.savefig(path)`` writes it.
    """
    if ax is None:  # a bare Figure: no pyplot state, works under any backend
        from matplotlib.figure import Figure

        ax = Figure(figsize=(6.4, 4.8)).add_subplot()
    if isinstance(image, (str, Path)):
        from seethrough_pgm.images import read_image

        img = read_image(image)[0]
    else:
        img = np.asarray(image)
    W, H = estimate.camera.width, estimate.camera.height
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None, extent=(-0.5, W - 0.5, H - 0.5, -0.5))
    segs, labels = estimate.segments, estimate.labels
    names = ("vertical", "horizontal 1", "horizontal 2")
    out = labels < 0
    if out.any():
        ax.plot(segs[out][:, [0, 2]].T, segs[out][:, [1, 3]].T, color="0.6", lw=0.8, alpha=0.8)
    for k in range(3):
        s = segs[labels == k]
        if len(s):
            ax.plot(s[:, [0, 2]].T, s[:, [1, 3]].T, color=_COLOURS[k], lw=1.6)
            ax.plot([], [], color=_COLOURS[k], lw=1.6, label=f"{names[k]} ({len(s)})")
    a, b, c = estimate.horizon
    if abs(b) > 1e-9:
        xs = np.array([-0.5, W - 0.5])
        ax.plot(xs, -(a * xs + c) / b, color="yellow", lw=1.5, ls="--", label="horizon")
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    if title is None:
        title = (f"pitch {estimate.pitch_deg:.1f}, roll {estimate.roll_deg:.1f}, "
                 f"hfov {estimate.fov_deg:.1f} deg, conf {estimate.confidence:.2f}"
                 + (" (fallback)" if estimate.fallback else "")
                 + ("" if estimate.focal_estimated or estimate.fallback
                    else f" (f: {estimate.focal_source})"))
    ax.set_title(title, fontsize=8)
    ax.legend(loc="lower right", fontsize=6, framealpha=0.7)
    return ax
