"""The exemplar baseline's detector: the bank's classifiers slid over a HOG pyramid, lifted to 3D.

Matching slides the views (or every exemplar) of an :class:`~seethrough_pgm.baselines.
exemplar_bank.ExemplarBank` over a HOG pyramid of the image (one ``torch`` convolution per
scale), keeps the best classifier per window, thresholds, and suppresses overlaps (greedy NMS);
each detection's box, model and observation angle become a 3D object
(:func:`seethrough_pgm.baselines.lift.lift_detections`). Importable from
:mod:`seethrough_pgm.baselines.exemplar` too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from seethrough_pgm.baselines.exemplar_bank import (
    _SCORE_SLOPE,
    CELL,
    CHAIR_HEIGHT,
    DEFAULT_BANK,
    MAX_CANDIDATES,
    TEMPLATE_BLOCKS,
    ExemplarBank,
    hog_blocks,
)
from seethrough_pgm.baselines.lift import hull_points, lift_detections, nms, world_azimuth
from seethrough_pgm.keypoints.detector import as_rgb_uint8
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.objects.models import model_from_id

__all__ = ["ExemplarDetector", "floor_consistent"]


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
