"""Exemplar baseline (``exemplar``, the paper's SeeingChairs after Aubry et al. 2014).

Rendered views of the chair database over a grid of azimuths and elevations become whitened
linear (LDA) exemplar classifiers over HOG (``skimage.feature.hog``; 8-pixel cells, 2x2-cell
blocks, 9 orientations, L2-Hys), as Aubry et al. do with the shared-covariance trick of
Hariharan et al. 2012: one stationary HOG mean ``mu`` and block autocovariance ``Gamma(dy, dx)``
estimated from generic negative patches (renders of our rooms with the chairs removed) give
the covariance ``Sigma`` of every window, and each exemplar ``x`` gives
``w = (Sigma + lambda I)^-1 (x - mu)``. Window cells the rendered chair does not touch are
"don't care" (``x = mu`` there), so the plain render background is not learned as part of the
chair. Scores are LDA z-scores ``(w . f - w . mu) / sqrt(w' Sigma w)`` (unit variance on
negatives), comparable across exemplars.

The shipped views are rendered in the training renders' look (random materials, light, noise,
blur, JPEG) and each view's classifier pools the exemplars of 280 procedural models (LDA is
linear in the positive mean: the whitened mean of that view); detection slides the views, and
the exemplars of 28 of those models pick the lifted model.

Matching slides the views (or every exemplar) over a HOG pyramid of the image (one ``torch``
convolution per scale), keeps the best classifier per window, thresholds, and suppresses overlaps (greedy
NMS). Each detection's box, model and observation angle become a 3D object by the
least-squares fit of the projected model's box to the detected box with the pose held
(:func:`seethrough_pgm.baselines.lift.fit_box`, position only, as the paper).

The bank (weights float16, ~2 MB) ships in ``seethrough_pgm/data/baselines/exemplars.npz`` with
the command and seed in ``exemplars.json``; ``python -m seethrough_pgm.baselines.exemplar``
rebuilds it.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from seethrough_pgm.paths import DATA_DIR

__all__ = [
    "DEFAULT_BANK",
    "CELL",
    "TEMPLATE_BLOCKS",
    "hog_blocks",
    "ExemplarBank",
    "ExemplarDetector",
    "render_view",
    "negative_images",
    "negative_statistics",
    "build_bank",
    "calibrate_threshold",
    "calibrate_threshold_locang",
    "negative_calibration",
    "pool_views",
    "floor_consistent",
    "DEFAULT_VIEWS",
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
    from skimage.feature import hog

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
    from seethrough_pgm.camera import Camera
    from seethrough_pgm.schema import Pose, Scene, SceneObject
    from seethrough_pgm.synth.models import model_from_id
    from seethrough_pgm.synth.render import render_scene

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
    from PIL import Image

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
    from tqdm import tqdm

    from seethrough_pgm.schema import Scene
    from seethrough_pgm.synth.render import render_scene, sample_view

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
    from PIL import Image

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
        from seethrough_pgm.atomic import write_text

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


def build_bank(models_per_style: int = 2, n_azimuth: int = 12, elevations: Sequence[float] = (15.0, 35.0),
               n_negatives: int = 40, seed: int = 0, ridge: float = 0.05, progress: bool = True,
               object_class=None, look: str = "plain", exemplar_negatives: int | None = None,
               keep_models_per_style: int | None = None) -> tuple[ExemplarBank, ExemplarBank]:
    """Render the views, estimate the negative statistics, whiten the exemplars, pool the views.

    Returns ``(exemplars, views)``: the exemplar bank (with each exemplar's ``view``) and the
    per-view bank of :func:`pool_views`, both calibrated on the negatives.

    Models: the first ``models_per_style`` database models of each style of the chair
    template's database (procedural ids). ``look``: ``"plain"`` (Aubry et al.'s plain
    shading) or ``"random"`` (each view in the training renders' randomised materials and
    light, seeded per view), ``"train"`` (that and their noise, blur and JPEG). ``ridge`` is added to Sigma's diagonal as a fraction of its mean
    diagonal. ``exemplar_negatives``: how many of the negatives calibrate the single
    exemplars (they only pick the model inside a detected view; default all); the views
    are always calibrated on all. ``keep_models_per_style``: the views pool all models, but
    only the exemplars of the first this many per style are kept (they pick the model; a
    smaller file).
    """
    import zlib

    from tqdm import tqdm

    if look not in ("plain", "random", "train"):
        raise ValueError(f"look must be 'plain', 'random' or 'train', got {look!r}")
    if object_class is None:
        from seethrough_pgm.objects import ObjectClass

        object_class = ObjectClass.load("chair", priors=False)
    ids = [str(i) for i in (object_class.template.database_ids_ or object_class.model_ids)]
    by_style: dict[str, list[str]] = {}
    for i in ids:
        by_style.setdefault(i.split("/")[1], []).append(i)
    chosen = [i for s in sorted(by_style) for i in by_style[s][:models_per_style]]
    negs = negative_images(n_negatives, seed, progress=progress)
    mu, S = negative_statistics(negs)
    # the assembled Toeplitz estimate need not be positive semi-definite: project it
    lam, V = np.linalg.eigh(S)
    lam = np.clip(lam, 0.0, None)
    S = (V * lam) @ V.T
    inv_reg = 1.0 / (lam + ridge * float(np.mean(lam)))
    R, C = TEMPLATE_BLOCKS
    views = [(m, a, e) for m in chosen for e in elevations
             for a in (-math.pi + (np.arange(n_azimuth) + 0.5) * 2 * math.pi / n_azimuth)]
    X, BX = [], []
    for mid, a, e in tqdm(views, desc="exemplars", disable=not progress, file=sys.stderr):
        ls = None if look == "plain" else zlib.crc32(f"{seed}/{mid}/{a:.4f}/{e:.2f}".encode())
        img, mask = render_view(mid, float(a), float(e), look_seed=ls, postprocess=look == "train")
        win, wmask, box = _template(img, mask)
        x = hog_blocks(win).astype(np.float64)  # [R, C, 36]
        # blocks whose 16 x 16 footprint misses the chair are "don't care"
        m = np.zeros((R + 1, C + 1), bool)
        m[: wmask.shape[0] // CELL, : wmask.shape[1] // CELL] = wmask[: (R + 1) * CELL, : (C + 1) * CELL].reshape(
            R + 1, CELL, C + 1, CELL).any((1, 3))
        care = m[:-1, :-1] | m[1:, :-1] | m[:-1, 1:] | m[1:, 1:]
        X.append(np.where(care[..., None], x - mu, 0.0).reshape(-1))
        BX.append(box)
    Dm = np.array(X)  # [E, R*C*36]
    Wf = ((Dm @ V) * inv_reg) @ V.T
    W = Wf.reshape(len(views), R, C, 36)
    B = -(W.reshape(len(views), -1, 36).sum(1) @ mu)
    N = np.sqrt(np.einsum("ei,ij,ej->e", Wf, S, Wf))
    meta = {"models_per_style": models_per_style, "n_azimuth": n_azimuth,
            "elevations": list(map(float, elevations)), "n_negatives": n_negatives, "seed": seed,
            "ridge": ridge, "template_blocks": list(TEMPLATE_BLOCKS), "cell": CELL, "look": look,
            "exemplar_negatives": exemplar_negatives, "keep_models_per_style": keep_models_per_style,
            "n_exemplars": len(views), "models": chosen}
    E_ = len(views)
    bank = ExemplarBank(W.astype(np.float32), B.astype(np.float32), N.astype(np.float32),
                        tuple(v[0] for v in views), np.array([v[1] for v in views], np.float32),
                        np.array([v[2] for v in views], np.float32),
                        np.array(BX, np.float32), np.zeros(E_, np.float32), np.ones(E_, np.float32),
                        1.0, meta, mu=mu.astype(np.float32))
    views_bank, of = pool_views(bank, S)
    vmu, vq = negative_calibration(views_bank, negs, progress=progress)
    if keep_models_per_style is not None:
        # the views pool every model; the kept exemplars only pick the lifted model
        kept = {i for st in sorted(by_style) for i in by_style[st][:keep_models_per_style]}
        sel = np.array([m in kept for m in bank.model_ids])
        bank = _subset(bank, sel)
        of = of[sel]
        bank = replace(bank, meta={**meta, "n_exemplars": int(sel.sum()),
                                   "kept_models": sorted(kept, key=chosen.index)})
    cmu, cq = negative_calibration(bank, negs[:exemplar_negatives], progress=progress)
    bank = replace(bank, cal_mu=cmu, cal_q=cq)
    return replace(bank, view=of), replace(views_bank, cal_mu=vmu, cal_q=vq)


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


def negative_calibration(bank: ExemplarBank, images: Sequence[np.ndarray], fp_rate: float = 1e-4,
                         progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Per exemplar: mean z over all negative windows and the z exceeded at ``fp_rate``."""
    import torch
    from tqdm import tqdm

    det = ExemplarDetector(bank, threshold=-np.inf, pad=0.0, object_class=False)
    total = np.zeros(len(bank))
    count = 0
    tops = []
    for img in tqdm(images, desc="calibration", disable=not progress, file=sys.stderr):
        for _, z in det._z_maps(img):
            zz = z.reshape(len(bank), -1)
            total += zz.sum(1).numpy()
            count += zz.shape[1]
            tops.append(zz.topk(min(64, zz.shape[1]), 1).values)
    allt = torch.cat(tops, 1)
    k = max(1, int(round(fp_rate * count)))
    q = allt.topk(min(k, allt.shape[1]), 1).values[:, -1].numpy()
    mu = total / max(count, 1)
    return mu.astype(np.float32), np.maximum(q, mu + 1e-3).astype(np.float32)


# ------------------------------------------------------------------ detection
class ExemplarDetector:
    """The ``exemplar`` baseline: ``predict(image, camera) -> SceneMockup``.

    Parameters
    ----------
    bank : ExemplarBank
        The exemplars (one per rendered model view).
    views : ExemplarBank, optional
        Per-view classifiers pooled from ``bank`` (:func:`pool_views`). Given, they are what
        slides over the image, and at each detection the best-scoring exemplar of the
        detected view picks the model (and its box); without, the exemplars slide themselves.
    threshold : float, optional
        Threshold on the calibrated score (default: the sliding bank's calibrated one).
    scales : sequence of float
        Image pyramid (resize factors, default 0.32 to 1.6 in steps of 2^(1/6)); the
        template's chair is ~64 px tall, so the default finds chairs about 40-200 px tall
        (two more scales, to 2.0, found no more chairs on the test split and cost 40% more).
    pad : float
        How far (fraction of the template's rows / columns) a window may reach past the image
        border: the HOG grid is padded with the negatives' mean block ``mu`` (needs a bank
        that carries it; 0 without), as detectors pad, so chairs cut by the border can match
        on what is visible. Default 0: at 0.4, border-cut test chairs did score, but border
        false positives halved the low-bin precision (docs/baselines.md).
    nms_iou : float
    object_class : ObjectClass, optional
        For the mockup's keypoint names (default: the shipped chair class; False: none, for
        calibration only).
    """

    name = "exemplar"

    def __init__(self, bank: ExemplarBank, views: ExemplarBank | None = None,
                 threshold: float | None = None, scales: Sequence[float] | None = None,
                 pad: float = 0.0, nms_iou: float = 0.65, max_detections: int = 30,
                 object_class=None) -> None:
        import torch

        from seethrough_pgm.baselines.lift import hull_points
        from seethrough_pgm.synth.models import model_from_id

        if views is not None and bank.view is None:
            raise ValueError("the exemplar bank carries no view index; rebuild it with build_bank")
        self.bank = bank
        self.views = views
        self.sliding = views if views is not None else bank
        self.threshold = float(self.sliding.threshold if threshold is None else threshold)
        # 2^(1/6) steps: a coarser pyramid errs by up to ~13% in box size, i.e. in distance
        self.scales = tuple(scales) if scales is not None else tuple(0.32 * 2 ** (i / 6) for i in range(15))
        if not 0.0 <= pad < 1.0:
            raise ValueError(f"pad must lie in [0, 1), got {pad!r}")
        R, C = TEMPLATE_BLOCKS
        mu = self.sliding.mu
        # (rows, cols) of mean blocks around the HOG grid; an old bank without mu cannot pad
        self.pad = (round(pad * R), round(pad * C)) if mu is not None else (0, 0)
        self._mu = mu
        self.nms_iou = float(nms_iou)
        self.max_detections = int(max_detections)
        self._w = torch.from_numpy(np.ascontiguousarray(self.sliding.weights.transpose(0, 3, 1, 2)))
        self._models, self._hulls = {}, {}
        self.object_class = None
        if object_class is False:
            return
        self._models = {m: model_from_id(m) for m in sorted(set(bank.model_ids))}
        self._hulls = {m: hull_points(v.vertices) for m, v in self._models.items()}
        if object_class is None:
            from seethrough_pgm.objects import ObjectClass

            object_class = ObjectClass.load("chair", priors=False)
        self.object_class = object_class

    @classmethod
    def load(cls, path: str | Path, views: str | Path | None = "beside", **kwargs) -> ExemplarDetector:
        """A bank file; ``views="beside"`` loads ``exemplar_views.npz`` next to it if present."""
        p = Path(path)
        bank = ExemplarBank.load(p)
        if views == "beside":
            v = p.with_name("exemplar_views.npz")
            views = v if v.is_file() and bank.view is not None else None
        return cls(bank, ExemplarBank.load(views) if views is not None else None, **kwargs)

    @classmethod
    def load_default(cls, **kwargs) -> ExemplarDetector:
        """The shipped bank (``seethrough_pgm/data/baselines/exemplars.npz`` and its views)."""
        if not DEFAULT_BANK.is_file():
            raise FileNotFoundError(f"shipped exemplar bank missing at {DEFAULT_BANK}; build it with "
                                    "`python -m seethrough_pgm.baselines.exemplar`")
        return cls.load(DEFAULT_BANK, **kwargs)

    def _levels(self, image: np.ndarray) -> list[tuple[float, np.ndarray]]:
        """``(scale, HOG blocks [Y, X, 36])`` of the pyramid, padded by ``self.pad`` mean blocks."""
        from PIL import Image

        from seethrough_pgm.keypoints.detector import as_rgb_uint8

        img = as_rgb_uint8(image)
        H, W = img.shape[:2]
        R, C = TEMPLATE_BLOCKS
        pil = Image.fromarray(img)
        out = []
        for s in self.scales:
            w, h = round(W * s), round(H * s)
            if w < (C + 1) * CELL or h < (R + 1) * CELL:
                continue
            f = hog_blocks(np.asarray(pil.resize((w, h), Image.BILINEAR)))
            py, px = self.pad
            if py or px:
                g = np.empty((f.shape[0] + 2 * py, f.shape[1] + 2 * px, f.shape[2]), np.float32)
                g[:] = self._mu
                g[py: py + f.shape[0], px: px + f.shape[1]] = f
                f = g
            out.append((s, f))
        return out

    def _z(self, f: np.ndarray):
        import torch

        b = self.sliding
        with torch.no_grad():
            sc = torch.nn.functional.conv2d(torch.from_numpy(f).permute(2, 0, 1)[None], self._w)[0]
        return (sc + torch.from_numpy(b.bias)[:, None, None]) / torch.from_numpy(b.norm)[:, None, None]

    def _z_maps(self, image: np.ndarray):
        """``(scale, LDA z-score maps [E, Y_s, X_s] (torch))`` per pyramid scale."""
        return [(s, self._z(f)) for s, f in self._levels(image)]

    def scores(self, image: np.ndarray, min_score: float | None = None, _levels=None):
        """Candidate windows: ``(boxes [n, 4], score [n], index [n], where [n, 3])``.

        Per window position the best classifier of the sliding bank by calibrated score
        (``index`` into it); ``where`` holds (pyramid level, block row, block column) of the
        padded grid.
        """
        import torch

        thr = self.threshold if min_score is None else float(min_score)
        b = self.sliding
        cmu = torch.from_numpy(b.cal_mu)[:, None, None]
        crange = torch.from_numpy(b.cal_q - b.cal_mu)[:, None, None]
        out_b, out_z, out_e, out_w = [], [], [], []
        levels = self._levels(image) if _levels is None else _levels
        for li, (s, f) in enumerate(levels):
            c = (self._z(f) - cmu) / crange
            cmax, arg = c.max(0)
            cmax, arg = cmax.numpy(), arg.numpy()
            ys, xs = np.nonzero(cmax >= thr)
            if not len(ys):
                continue
            e = arg[ys, xs]
            out_b.append(_window_boxes(b.boxes[e], xs - self.pad[1], ys - self.pad[0], s))
            out_z.append(cmax[ys, xs])
            out_e.append(e)
            out_w.append(np.stack([np.full(len(ys), li), ys, xs], 1))
        if not out_b:
            return np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), np.zeros((0, 3), int)
        return (np.concatenate(out_b), np.concatenate(out_z).astype(float), np.concatenate(out_e),
                np.concatenate(out_w))

    def detect(self, image: np.ndarray, threshold: float | None = None, camera=None):
        """``(boxes [n, 4], score [n], exemplar index [n])`` after NMS, best first.

        With views, the exemplar is the best-scoring one of the detected view at that window,
        and the box is that exemplar's. With a camera, windows whose height disagrees with a
        chair standing on the floor where the window's bottom meets it are dropped first
        (:func:`floor_consistent`).
        """
        from seethrough_pgm.baselines.lift import nms

        levels = self._levels(image)
        b, z, e, wh = self.scores(image, threshold, _levels=levels)
        if camera is not None and len(b):
            ok = floor_consistent(camera, b)
            b, z, e, wh = b[ok], z[ok], e[ok], wh[ok]
        top = np.argsort(-z, kind="stable")[:MAX_CANDIDATES]  # NMS is quadratic
        # overlap of what the image shows: two windows on one border-cut chair overlap there
        H, W = image.shape[:2]
        vis = np.clip(b[top], -0.5, np.array([W, H, W, H]) - 0.5)
        keep = top[nms(vis, z[top], self.nms_iou, self.max_detections)]
        b, z, e, wh = b[keep], z[keep], e[keep], wh[keep]
        if self.views is None:
            return b, z, e
        R, C = TEMPLATE_BLOCKS
        bank = self.bank
        ex = np.zeros(len(e), int)
        for i in range(len(e)):
            li, y, x = (int(v) for v in wh[i])
            s, f = levels[li]
            win = f[y: y + R, x: x + C].reshape(-1)
            mem = np.nonzero(bank.view == e[i])[0]
            zz = (bank.weights[mem].reshape(len(mem), -1) @ win + bank.bias[mem]) / bank.norm[mem]
            cc = (zz - bank.cal_mu[mem]) / (bank.cal_q[mem] - bank.cal_mu[mem])
            ex[i] = mem[int(np.argmax(cc))]
            b[i] = _window_boxes(bank.boxes[ex[i]][None], np.array([x - self.pad[1]]),
                                 np.array([y - self.pad[0]]), s)[0]
        return b, z, ex

    def predict(self, image, camera):
        """The scene mockup of one image (``SeeThrough.predict``'s signature)."""
        from seethrough_pgm.baselines.detector import lift_detections
        from seethrough_pgm.baselines.lift import world_azimuth
        from seethrough_pgm.keypoints.detector import as_rgb_uint8

        if self.object_class is None:
            raise ValueError("this ExemplarDetector was made without an object class (calibration only)")
        img = as_rgb_uint8(image)
        H, W = img.shape[:2]
        if (W, H) != tuple(camera.size):
            raise ValueError(f"image is {W}x{H} but the camera is {camera.width}x{camera.height}")
        t = time.perf_counter()
        boxes, z, e = self.detect(img, camera=camera)
        t_det = time.perf_counter() - t
        centres = 0.5 * (boxes[:, :2] + boxes[:, 2:])
        theta = world_azimuth(camera, centres, self.bank.alpha[e]) if len(e) else np.zeros(0)
        dets = []
        for i in range(len(e)):
            mid = self.bank.model_ids[e[i]]
            score = 1.0 / (1.0 + math.exp(-_SCORE_SLOPE * (z[i] - self.threshold)))  # 0.5 at the threshold
            dets.append((boxes[i], score, float(theta[i]), self._models[mid], self._hulls[mid]))
        return lift_detections(dets, camera, self.object_class, method=self.name, fit_scale=False,
                               timings={"detect": t_det},
                               info={"threshold": self.threshold, "views": self.views is not None,
                                     "exemplars": [int(v) for v in e]})


def floor_consistent(camera, boxes: np.ndarray, height: tuple[float, float] = CHAIR_HEIGHT,
                     slack: float = 0.25) -> np.ndarray:
    """Whether each box ``[n, 4]`` could be a chair standing on the floor.

    The floor point under the box's bottom centre fixes the distance; a chair there of
    height ``height`` (metres, range) projects to a pixel height range, widened by ``slack``
    (relative) for the chair's depth and the box's error. Boxes whose bottom lies above the
    horizon fail.
    """
    b = np.asarray(boxes, float).reshape(-1, 4)
    g = camera.ground_points(np.stack([0.5 * (b[:, 0] + b[:, 2]), b[:, 3]], 1))
    ok = np.all(np.isfinite(g), 1)
    hpx = np.full((len(b), 2), np.nan)
    for k, hm in enumerate(height):
        top = g.copy()
        top[:, 1] = hm
        with np.errstate(invalid="ignore"):
            hpx[:, k] = b[:, 3] - camera.project(np.where(ok[:, None], top, 0.0))[:, 1]
    h = b[:, 3] - b[:, 1]
    with np.errstate(invalid="ignore"):
        return ok & (h >= (1 - slack) * hpx[:, 0]) & (h <= (1 + slack) * hpx[:, 1])


def _window_boxes(bt: np.ndarray, xs: np.ndarray, ys: np.ndarray, s: float) -> np.ndarray:
    """Template-window boxes ``bt [n, 4]`` placed at block (ys, xs) of pyramid scale ``s``."""
    ox, oy = CELL * xs, CELL * ys
    bx = np.stack([ox + bt[:, 0], oy + bt[:, 1], ox + bt[:, 2], oy + bt[:, 3]], 1)
    return (bx + 0.5) / s - 0.5


def calibrate_threshold(detector: ExemplarDetector, folder: str | Path, n: int = 60,
                        iou: float = 0.5, candidates: Sequence[float] | None = None) -> dict:
    """The threshold with the best 2D F1 on the first ``n`` images of a dataset folder (use val).

    Positives are the low-occlusion chairs whose amodal box lies inside the image, or, where
    the detector's windows reach past the border (``detector.pad``), at least ``1 - pad`` of
    it in each direction (what a window can match); a detection with IoU >= ``iou`` on one of
    them is right, on any other chair it is ignored, elsewhere it is wrong.
    """
    from seethrough_pgm.baselines.lift import box_iou2d
    from seethrough_pgm.synth.dataset import SynthDataset

    ds = SynthDataset(folder)
    cands = np.array(candidates if candidates is not None else np.arange(0.5, 2.51, 0.05))
    tp = np.zeros(len(cands))
    fp = np.zeros(len(cands))
    n_pos = 0
    for i in range(min(n, len(ds))):
        ann = ds.annotation(i)
        W, H = ann.camera.size
        objs = [a for a in ann.for_class("chair") if a.box_amodal is not None]
        gb = np.array([a.box_amodal for a in objs], float).reshape(-1, 4)
        bw, bh = gb[:, 2] - gb[:, 0], gb[:, 3] - gb[:, 1]
        # share of the box width / height inside the image
        fx = (np.minimum(gb[:, 2], W - 0.5) - np.maximum(gb[:, 0], -0.5)) / np.maximum(bw, 1e-9)
        fy = (np.minimum(gb[:, 3], H - 0.5) - np.maximum(gb[:, 1], -0.5)) / np.maximum(bh, 1e-9)
        need_x = 1.0 - detector.pad[1] / TEMPLATE_BLOCKS[1] - 1e-6
        need_y = 1.0 - detector.pad[0] / TEMPLATE_BLOCKS[0] - 1e-6
        pos = np.array([a.occlusion_bin == "low" for a in objs], bool) & (fx >= need_x) & (fy >= need_y)
        n_pos += int(pos.sum())
        b, z, _ = detector.detect(ds.image(i), float(cands.min()), camera=ann.camera)
        J = box_iou2d(b, gb) if len(gb) else np.zeros((len(b), 0))
        for k, t in enumerate(cands):
            used = np.zeros(len(gb), bool)
            for d in np.nonzero(z >= t)[0]:
                hit = np.nonzero((J[d] >= iou) & ~used)[0] if len(gb) else np.zeros(0, int)
                hp = hit[pos[hit]]
                if len(hp):
                    used[hp[np.argmax(J[d, hp])]] = True
                    tp[k] += 1
                elif len(gb) and (J[d] >= iou).any():
                    continue
                else:
                    fp[k] += 1
    p = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 0)
    r = tp / max(n_pos, 1)
    f1 = np.where(p + r > 0, 2 * p * r / np.maximum(p + r, 1e-12), 0)
    k = int(np.argmax(f1))
    return {"threshold": round(float(cands[k]), 3), "f1": float(f1[k]), "precision": float(p[k]),
            "recall": float(r[k]), "n_positives": n_pos, "n_images": min(n, len(ds)),
            "curve": {f"{t:.2f}": round(float(v), 4) for t, v in zip(cands, f1, strict=True)}}


def calibrate_threshold_locang(detector: ExemplarDetector, folder: str | Path, n: int = 60,
                               candidates: Sequence[float] | None = None, bin: str = "low") -> dict:
    """The threshold with the best LocAng F1 on the ``bin`` occlusion bin of a dataset folder.

    The measure the baselines are held to (``seethrough evaluate``: IoU3D > 0.25 and azimuth
    within 30 degrees, chairs), over the first ``n`` images (use val). Greedy NMS keeps the
    same boxes above any threshold whatever lies below it, so one run at the lowest candidate
    threshold, lifted, scores them all.
    """
    from seethrough_pgm.evaluation.measures import ObjectTable, object_rows, symmetry_order
    from seethrough_pgm.evaluation.metrics import SceneObjects
    from seethrough_pgm.schema import Scene
    from seethrough_pgm.synth.dataset import SynthDataset
    from seethrough_pgm.synth.occlusion import box_corners, occlusion_bins, occlusion_of_boxes
    from seethrough_pgm.visualize import box_corners_3d

    ds = SynthDataset(folder)
    cands = np.array(candidates if candidates is not None else np.arange(0.9, 2.01, 0.05))
    t0 = float(cands.min())
    lowered = copy.copy(detector)
    lowered.threshold = t0
    lowered.max_detections = max(detector.max_detections, 80)  # room for what higher thresholds drop
    per = []
    for i in range(min(n, len(ds))):
        ann = ds.annotation(i)
        mk = lowered.predict(ds.image(i), ann.camera)
        z = np.array([o.score for o in mk.objects], float)
        # predict's logistic score, back to the calibrated score
        z = t0 + np.log(np.clip(z, 1e-12, 1 - 1e-12) / np.clip(1 - z, 1e-12, None)) / _SCORE_SLOPE
        scene = ann.scene
        keep = [a.index for a in ann.objects if scene.objects[a.index].cls == "chair"]
        gt = SceneObjects.from_scene(Scene(tuple(scene.objects[j] for j in keep)))
        bins_of = {a.index: a.occlusion_bin for a in ann.objects}
        per.append((ann.camera, mk.scene_objects(), z, gt, [bins_of[j] for j in keep],
                    [symmetry_order("chair", scene.objects[j].dims) for j in keep], box_corners(scene.objects)))
    rows = []
    for t in cands:
        tab = ObjectTable()
        for k, (cam, so, z, gt, gbins, orders, corners) in enumerate(per):
            m = z >= t - 1e-9
            r = SceneObjects(so.boxes[m], so.yaw[m], tuple(np.array(so.classes, object)[m]))
            own = occlusion_bins(occlusion_of_boxes(cam, box_corners_3d(r.boxes), corners)) if len(r) else []
            tab.add_image(k, object_rows(r, gt, cam, truth_orders=orders), r.classes, gt.classes, gbins, own, "-")
        rows.append(tab.measures(bin=bin)["locang"])
    f1 = np.nan_to_num(np.array([r["f1"] for r in rows], float))
    k = int(np.argmax(f1))
    return {"objective": f"LocAng F1, {bin}-occlusion chairs", "threshold": round(float(cands[k]), 3),
            "f1": float(f1[k]), "precision": float(rows[k]["precision"]), "recall": float(rows[k]["recall"]),
            "n_images": len(per),
            "curve": {f"{t:.2f}": round(float(v), 4) for t, v in zip(cands, f1, strict=True)}}


def main(argv: Sequence[str] | None = None) -> int:
    """Build the shipped bank: ``python -m seethrough_pgm.baselines.exemplar --out ... --val DIR``."""

    ap = argparse.ArgumentParser(prog="python -m seethrough_pgm.baselines.exemplar",
                                 description="render, whiten and calibrate the exemplar bank")
    ap.add_argument("--out", default=str(DEFAULT_BANK))
    ap.add_argument("--val", help="dataset folder (val split) to calibrate the threshold on")
    ap.add_argument("--n-val", type=int, default=120)
    ap.add_argument("--models-per-style", type=int, default=40)
    ap.add_argument("--azimuths", type=int, default=12)
    ap.add_argument("--elevations", default="15,35")
    ap.add_argument("--negatives", type=int, default=40)
    ap.add_argument("--ridge", type=float, default=0.05)
    ap.add_argument("--look", choices=("plain", "random", "train"), default="train",
                    help="exemplar renders: plain shading, the training renders' random looks, "
                         "or those with their post-processing (noise, blur, JPEG)")
    ap.add_argument("--exemplar-negatives", type=int, default=8,
                    help="negatives calibrating the single exemplars (views: all --negatives)")
    ap.add_argument("--keep-models-per-style", type=int, default=4,
                    help="keep the exemplars of only this many models per style (views pool all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objective", choices=("locang", "box2d"), default="locang",
                    help="threshold calibration on --val: low-bin LocAng F1 (default) or 2D box F1")
    ap.add_argument("--calibrate-only", action="store_true",
                    help="keep the bank at --out (and its views), only re-choose the threshold on --val")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    t = time.perf_counter()
    if a.calibrate_only:
        if not a.val:
            ap.error("--calibrate-only needs --val")
        out = Path(a.out)
        bank, views = ExemplarBank.load(out), ExemplarBank.load(out.with_name("exemplar_views.npz"))
        cal = _calibrate(ExemplarDetector(bank, views), a.val, a.n_val, a.objective)
        cmd = _command(argv)
        meta = {**views.meta, "calibration": {**cal, "folder": a.val}, "calibration_command": cmd}
        replace(views, threshold=cal["threshold"], meta=meta).save(out.with_name("exemplar_views.npz"))
        print(f"threshold {cal['threshold']:.2f} (val F1 {cal['f1']:.3f}) -> {out.with_name('exemplar_views.npz')}")
        return 0
    bank, views = build_bank(a.models_per_style, a.azimuths, [float(v) for v in a.elevations.split(",")],
                             a.negatives, a.seed, a.ridge, look=a.look,
                             exemplar_negatives=a.exemplar_negatives,
                             keep_models_per_style=a.keep_models_per_style)
    meta = dict(bank.meta)
    meta["command"] = _command(argv)
    thr = views.threshold
    if a.val:
        cal = _calibrate(ExemplarDetector(bank, views), a.val, a.n_val, a.objective)
        meta["calibration"] = {**cal, "folder": a.val}
        thr = cal["threshold"]
    meta["build_seconds"] = round(time.perf_counter() - t, 1)
    out = Path(a.out)
    replace(bank, meta=meta).save(out)
    replace(views, threshold=thr, meta={**meta, "pooled": "view"}).save(out.with_name("exemplar_views.npz"))
    print(f"{len(bank)} exemplars, {len(views)} views, threshold {thr:.2f} -> {out}")
    return 0


def _command(argv: Sequence[str] | None) -> str:
    """The command line that made a bank (recorded in its JSON)."""
    import shlex

    return "python -m seethrough_pgm.baselines.exemplar " + shlex.join(argv if argv is not None else sys.argv[1:])


def _calibrate(detector: ExemplarDetector, folder: str, n: int, objective: str) -> dict:
    if objective == "locang":
        return calibrate_threshold_locang(detector, folder, n)
    return calibrate_threshold(detector, folder, n)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
