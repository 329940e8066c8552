"""Line segments of an image (:func:`detect_segments`): step 1 of the camera estimation.

Part of :mod:`seethrough_pgm.camera_estimation` (which re-exports its names).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image
from scipy import ndimage as ndi
from skimage.feature import canny
from skimage.measure import label
from skimage.transform import rescale

from seethrough_pgm.images import read_image


# ----------------------------------------------------------------------------- image input
def _to_gray(image: Any) -> np.ndarray:
    """Float gray image in [0, 1] from an array (H, W) / (H, W, 3|4), a PIL image or a path."""
    if isinstance(image, (str, Path)):
        image = read_image(image)[0]
    elif isinstance(image, Image.Image):
        image = np.asarray(image.convert("RGB"))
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
