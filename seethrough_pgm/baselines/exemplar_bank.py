"""The exemplar baseline's bank: HOG features, rendered views, negatives and the LDA classifiers.

:class:`ExemplarBank` holds whitened linear (LDA) exemplar classifiers over HOG
(:func:`hog_blocks`) of rendered views (:func:`render_view`), with the stationary negative
statistics (:func:`negative_statistics` over :func:`negative_images`); :func:`pool_views`
pools the exemplars of each view. The detector that slides them is
:mod:`seethrough_pgm.baselines.exemplar_detector`; building and calibrating a bank is
:mod:`seethrough_pgm.baselines.exemplar` (where every name here is importable too).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from PIL import Image
from skimage.feature import hog
from tqdm import tqdm

from seethrough_pgm.atomic import write_text
from seethrough_pgm.objects.models import model_from_id
from seethrough_pgm.paths import DATA_DIR
from seethrough_pgm.synth.render import render_scene, sample_view
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.schema import Pose, Scene, SceneObject

__all__ = [
    "DEFAULT_BANK",
    "DEFAULT_VIEWS",
    "CELL",
    "TEMPLATE_BLOCKS",
    "hog_blocks",
    "render_view",
    "negative_images",
    "negative_statistics",
    "ExemplarBank",
    "pool_views",
]

#: Shipped bank (weights) and its meta JSON beside it.
DEFAULT_BANK = DATA_DIR / "baselines" / "exemplars.npz"
#: The per-view classifiers pooled from it (what detection slides; exemplars pick the model).
DEFAULT_VIEWS = DATA_DIR / "baselines" / "exemplar_views.npz"
#: HOG cell size in pixels.
CELL = 8
#: Template size in HOG blocks (rows, cols); the window is ``(R + 1) * CELL`` x ``(C + 1) * CELL``.
TEMPLATE_BLOCKS = (8, 6)
#: Chair heights (metres) the floor-consistency test allows.
CHAIR_HEIGHT = (0.7, 1.1)
#: Windows kept (best z first) for non-maximum suppression.
MAX_CANDIDATES = 600
_MARGIN = 4  # pixels between the object's box and the template window
#: Slope of the mockup score ``1 / (1 + exp(-SCORE_SLOPE (score - threshold)))`` (0.5 at it).
_SCORE_SLOPE = 4.0



def hog_blocks(image: np.ndarray) -> np.ndarray:
    """HOG block features ``[Y, X, 36]`` (float32) of an RGB or grey image.

    Block ``(r, c)`` covers pixels ``[8r, 8r + 16) x [8c, 8c + 16)``.
    """
    a = np.asarray(image)
    kw = {"channel_axis": -1} if a.ndim == 3 else {}
    f = hog(a, orientations=9, pixels_per_cell=(CELL, CELL), cells_per_block=(2, 2),
            block_norm="L2-Hys", feature_vector=False, **kw)
    return f.reshape(f.shape[0], f.shape[1], -1).astype(np.float32)


# ------------------------------------------------------------------ rendering exemplars
def render_view(model_id: str, alpha: float, elevation_deg: float, size: int = 160,
                distance: float = 3.0, fov_deg: float = 25.0, look_seed: int | None = None,
                postprocess: bool = False):
    """Render one database model seen at observation angle ``alpha`` and elevation.

    The camera stands ``distance`` metres away looking at the chair's mid-height (0.45 m)
    along world +z (ray azimuth pi), so the chair's world azimuth is ``alpha + pi``. Plain
    look by default; with ``look_seed`` the training renders' randomised materials and light
    (seeded), and with ``postprocess`` also their noise, blur and JPEG. Returns ``(image [H, W, 3] uint8, mask [H, W] bool)``.
    """
    m = model_from_id(model_id)
    h = 0.45 + distance * math.tan(math.radians(elevation_deg))
    cam = Camera.look(height_m=h, pitch_deg=elevation_deg, yaw_deg=0.0, fov_deg=fov_deg,
                      width=size, height=size, x=0.0, z=-distance)
    sc = Scene((SceneObject("chair", Pose(0.0, 0.0, float(alpha) + math.pi, 1.0), m.dims,
                            m.model_id, m.style),))
    r = render_scene(sc, cam, rng=0 if look_seed is None else int(look_seed),
                     randomize=look_seed is not None, postprocess=postprocess)
    return r.image, r.instance == 1


def _template(image: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window image (TH x TW), its object mask and the object box in window pixels."""
    R, C = TEMPLATE_BLOCKS
    TH, TW = (R + 1) * CELL, (C + 1) * CELL
    ys, xs = np.nonzero(mask)
    ox0, oy0, ox1, oy1 = xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5
    k = min((TW - 2 * _MARGIN) / (ox1 - ox0), (TH - 2 * _MARGIN) / (oy1 - oy0))
    cx, cy = 0.5 * (ox0 + ox1), 0.5 * (oy0 + oy1)
    wx0, wy0 = cx - 0.5 * TW / k, cy - 0.5 * TH / k
    ext = (wx0, wy0, wx0 + TW / k, wy0 + TH / k)
    bg = tuple(int(v) for v in np.median(image[~mask], 0)) if (~mask).any() else (128, 128, 128)
    win = Image.fromarray(image).transform((TW, TH), Image.EXTENT, ext, Image.BILINEAR, fillcolor=bg)
    msk = Image.fromarray(mask.astype(np.uint8) * 255).transform((TW, TH), Image.EXTENT, ext,
                                                                  Image.BILINEAR, fillcolor=0)
    box = np.array([(ox0 - wx0) * k, (oy0 - wy0) * k, (ox1 - wx0) * k, (oy1 - wy0) * k])
    return np.asarray(win), np.asarray(msk) > 64, box


# ------------------------------------------------------------------ negatives
def negative_images(n_images: int = 40, seed: int = 0, progress: bool = True) -> list[np.ndarray]:
    """Generic negatives: renders of random rooms (``sample_view``) with the chairs removed."""
    out = []
    for i in tqdm(range(n_images), desc="negatives", disable=not progress, file=sys.stderr):
        scene, cam = sample_view(np.random.default_rng([seed, 7, i]))
        scene = Scene(tuple(o for o in scene.objects if o.cls != "chair"), scene.room, scene.layout)
        out.append(render_scene(scene, cam, rng=np.random.default_rng([seed, 8, i])).image)
    return out


def negative_statistics(images: Sequence[np.ndarray], scales: Sequence[float] = (0.6, 1.0, 1.4)
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Stationary HOG mean ``mu [36]`` and window covariance ``Sigma [R*C*36, R*C*36]``.

    Over negative images at several scales: ``Gamma(dy, dx) = E[(f(p) - mu)(f(p + d) - mu)^T]``
    over all block positions, assembled into the block-Toeplitz covariance of an ``R x C``
    window (Hariharan et al. 2012).
    """
    R, C = TEMPLATE_BLOCKS
    D = 36
    feats = []
    for img in images:
        for s in scales:
            W, H = img.shape[1], img.shape[0]
            im = np.asarray(Image.fromarray(img).resize((max(24, round(W * s)), max(24, round(H * s))),
                                                        Image.BILINEAR))
            feats.append(hog_blocks(im).astype(np.float64))
    mu = np.concatenate([f.reshape(-1, D) for f in feats]).mean(0)
    # autocovariance for offsets dy in [0, R), dx in (-C, C)
    G = np.zeros((R, 2 * C - 1, D, D))
    n = np.zeros((R, 2 * C - 1))
    for f in feats:
        f = f - mu
        Y, X = f.shape[:2]
        for dy in range(R):
            for dx in range(-C + 1, C):
                a = f[: Y - dy, max(0, -dx): X - max(0, dx)]
                b = f[dy:, max(0, dx): max(0, dx) + a.shape[1]]
                if a.size == 0:
                    continue
                G[dy, dx + C - 1] += np.einsum("yxi,yxj->ij", a, b)
                n[dy, dx + C - 1] += a.shape[0] * a.shape[1]
    G /= np.maximum(n, 1)[..., None, None]
    # Sigma[(r1, c1), (r2, c2)] = Gamma(r2 - r1, c2 - c1), Gamma(-d) = Gamma(d)^T
    idx = [(r, c) for r in range(R) for c in range(C)]
    S = np.zeros((R * C, D, R * C, D))
    for i, (r1, c1) in enumerate(idx):
        for j, (r2, c2) in enumerate(idx):
            dy, dx = r2 - r1, c2 - c1
            S[i, :, j, :] = G[dy, dx + C - 1] if dy >= 0 else G[-dy, -dx + C - 1].T
    S = S.reshape(R * C * D, R * C * D)
    return mu, 0.5 * (S + S.T)


# ------------------------------------------------------------------ the bank
@dataclass(frozen=True, eq=False)
class ExemplarBank:
    """Exemplar LDA classifiers.

    Attributes
    ----------
    weights : float32 [E, R, C, 36]
    bias : float32 [E]
        ``-w . mu`` (the score ``w . f + bias`` is 0 on average over negatives).
    norm : float32 [E]
        ``sqrt(w' Sigma w)``: z-score = (w . f + bias) / norm.
    model_ids : tuple of str [E]
    alpha : float32 [E]
        Observation angle of each exemplar (radians).
    elevation : float32 [E]
        Degrees.
    boxes : float32 [E, 4]
        Object box inside the template window (window pixels).
    cal_mu, cal_q : float32 [E]
        Per-exemplar affine calibration (as Aubry et al.): mean z on negative images and the
        z of a 1e-4 false-positive rate there; the calibrated score is
        ``(z - cal_mu) / (cal_q - cal_mu)`` (1 at that rate).
    threshold : float
        Default threshold on the calibrated score.
    view : int [E] or None
        Index of each exemplar's view (azimuth, elevation) in the pooled view bank.
    mu : float32 [36] or None
        The negatives' stationary HOG block mean (what windows reaching past the image
        border see there: no evidence either way).
    meta : dict
    """

    weights: np.ndarray
    bias: np.ndarray
    norm: np.ndarray
    model_ids: tuple[str, ...]
    alpha: np.ndarray
    elevation: np.ndarray
    boxes: np.ndarray
    cal_mu: np.ndarray
    cal_q: np.ndarray
    threshold: float = 1.0
    meta: dict = field(default_factory=dict)
    view: np.ndarray | None = None
    mu: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.model_ids)

    def save(self, path: str | Path) -> None:
        """``.npz`` (weights float16) and ``.json`` meta beside it."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp.npz")
        np.savez_compressed(tmp, weights=self.weights.astype(np.float16), bias=self.bias,
                            norm=self.norm, model_ids=np.array(self.model_ids), alpha=self.alpha,
                            elevation=self.elevation, boxes=self.boxes, cal_mu=self.cal_mu,
                            cal_q=self.cal_q, threshold=np.array(self.threshold),
                            view=np.full(len(self), -1) if self.view is None else self.view,
                            mu=np.full(36, np.nan, np.float32) if self.mu is None else self.mu)
        tmp.replace(p)
        write_text(p.with_suffix(".json"), json.dumps({**self.meta, "threshold": self.threshold},
                                                      indent=1, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> ExemplarBank:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no exemplar bank there")
        try:
            z = np.load(p, allow_pickle=False)
            w = z["weights"].astype(np.float32)
        except Exception as exc:  # noqa: BLE001 - any reading problem is a bad file
            raise ValueError(f"{p}: not an exemplar bank ({exc})") from None
        side = p.with_suffix(".json")
        meta = json.loads(side.read_text()) if side.is_file() else {}
        return cls(w, z["bias"].astype(np.float32), z["norm"].astype(np.float32),
                   tuple(str(s) for s in z["model_ids"]), z["alpha"].astype(np.float32),
                   z["elevation"].astype(np.float32), z["boxes"].astype(np.float32),
                   z["cal_mu"].astype(np.float32), z["cal_q"].astype(np.float32),
                   float(z["threshold"]), meta,
                   z["view"].astype(int) if "view" in z and (z["view"] >= 0).all() else None,
                   z["mu"].astype(np.float32) if "mu" in z and np.isfinite(z["mu"]).all() else None)




def _subset(bank: ExemplarBank, sel: np.ndarray) -> ExemplarBank:
    """The exemplars ``sel`` (bool [E]) of a bank."""
    return replace(bank, weights=bank.weights[sel], bias=bank.bias[sel], norm=bank.norm[sel],
                   model_ids=tuple(m for m, k in zip(bank.model_ids, sel, strict=True) if k),
                   alpha=bank.alpha[sel], elevation=bank.elevation[sel], boxes=bank.boxes[sel],
                   cal_mu=bank.cal_mu[sel], cal_q=bank.cal_q[sel],
                   view=None if bank.view is None else bank.view[sel])


def pool_views(bank: ExemplarBank, S: np.ndarray | None = None) -> tuple[ExemplarBank, np.ndarray]:
    """One LDA classifier per view (azimuth, elevation): the mean of its exemplars' weights.

    LDA is linear in the positive mean, so this is the whitened classifier of the view's
    mean HOG over the database models: less specific than one exemplar, far less noisy.
    Returns the view bank (uncalibrated) and each exemplar's view index.
    """
    keys = [(round(float(a), 4), round(float(e), 4)) for a, e in zip(bank.alpha, bank.elevation, strict=True)]
    uk = sorted(set(keys))
    of = np.array([uk.index(k) for k in keys])
    W = np.stack([bank.weights[of == v].mean(0) for v in range(len(uk))])
    B = np.array([bank.bias[of == v].mean() for v in range(len(uk))], np.float32)
    if S is not None:
        flat = W.reshape(len(uk), -1).astype(np.float64)
        N = np.sqrt(np.einsum("vi,ij,vj->v", flat, S, flat)).astype(np.float32)
    else:
        N = np.ones(len(uk), np.float32)
    first = [int(np.nonzero(of == v)[0][0]) for v in range(len(uk))]
    out = ExemplarBank(W.astype(np.float32), B, N, tuple(bank.model_ids[i] for i in first),
                       bank.alpha[first], bank.elevation[first],
                       np.stack([bank.boxes[of == v].mean(0) for v in range(len(uk))]).astype(np.float32),
                       np.zeros(len(uk), np.float32), np.ones(len(uk), np.float32), bank.threshold,
                       {**bank.meta, "pooled": "view"}, mu=bank.mu)
    return out, of
