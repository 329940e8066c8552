"""Direct-detection baseline (``detector``, the paper's FasterRCNN3D): CenterNet on our renders.

A CNN trained from scratch on the same renders and with the same kind of budget as the
keypoint network predicts, per chair, its 2D (amodal) box centre as a heatmap peak, the box's
size, the sub-cell offset of the centre, and the observation angle ``alpha`` (azimuth relative
to the viewing ray, see :mod:`seethrough_pgm.baselines.lift`) as 12 bins plus a residual per
bin. The backbone is the keypoint network's own (:class:`~seethrough_pgm.keypoints.model.
KeypointNet`'s residual encoder and FPN decoder at stride 4, its 1-channel head serving as the
centre heatmap); the heads are CenterNet's (3x3 conv, ReLU, 1x1 conv). Training reuses the
keypoint training's augmentation (zoom, shift, flip, colour, blur, noise, JPEG; a flip
negates ``alpha``), its quality focal loss (on the centre heatmap) and its EMA / AdamW /
warm-up + cosine recipe.

Each detection is lifted to 3D with the camera and the chair template: the world azimuth is
``alpha`` plus the azimuth of the ray through the box centre, and the floor position and
scale of one mean-shape model (the shipped weights: :data:`SHIPPED_LIFT_MODEL`; otherwise the
database model whose keypoints lie nearest the template mean) are
the least-squares fit of its projected box to the detected box (:func:`~seethrough_pgm.
baselines.lift.fit_box`).

>>> det = CenterNetDetector.load_default()              # doctest: +SKIP
>>> mockup = det.predict(image, camera)                 # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import json
import math
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from seethrough_pgm.atomic import atomic_path, write_text
from seethrough_pgm.paths import DATA_DIR

__all__ = [
    "DEFAULT_WEIGHTS",
    "DetectorConfig",
    "DetectorTrainConfig",
    "DetectionData",
    "CenterNet",
    "CenterNetDetector",
    "load_detection_data",
    "detection_targets",
    "detection_loss",
    "decode",
    "train_detector",
]

#: Cells whose target Gaussian exceeds this regress size and angle (dense regression).
DENSE_MIN = 0.3
#: Shipped weights (``seethrough train-detector``; command and seed in the ``.json`` beside).
DEFAULT_WEIGHTS = DATA_DIR / "baselines" / "detector.pt"
#: The model the shipped weights lift every detection to, as evaluated in the study: the database
#: model nearest the mean of the chair template (then kept at 85% of the variance) in PCA space.
#: Pinned so that the baseline does not change when the shipped template does.
SHIPPED_LIFT_MODEL = "chair/four_leg_solid/1461111207"


def _kp_defaults():
    from seethrough_pgm.keypoints.model import ModelConfig

    return ModelConfig()


@dataclass(frozen=True)
class DetectorConfig:
    """Architecture of :class:`CenterNet` (backbone sizes are the keypoint network's)."""

    widths: tuple[int, ...] = field(default_factory=lambda: _kp_defaults().widths)
    blocks: tuple[int, ...] = field(default_factory=lambda: _kp_defaults().blocks)
    decoder: int = field(default_factory=lambda: _kp_defaults().decoder)
    input_size: tuple[int, int] = field(default_factory=lambda: _kp_defaults().input_size)
    n_bins: int = 12
    head: int = 48
    cls: str = "chair"

    def __post_init__(self) -> None:
        object.__setattr__(self, "widths", tuple(int(v) for v in self.widths))
        object.__setattr__(self, "blocks", tuple(int(v) for v in self.blocks))
        object.__setattr__(self, "input_size", tuple(int(v) for v in self.input_size))
        if self.n_bins < 2:
            raise ValueError(f"n_bins must be >= 2, got {self.n_bins}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DetectorConfig:
        return cls(**d)

    @property
    def map_shape(self) -> tuple[int, int]:
        w, h = self.input_size
        return (h + 3) // 4, (w + 3) // 4


def _head(cin: int, mid: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, mid, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(mid, cout, 1))


class CenterNet(nn.Module):
    """The keypoint network's backbone with CenterNet heads.

    ``forward`` takes normalised images ``[B, 3, H, W]`` and returns a dict of stride-4 maps:
    ``heat`` (logits [B, 1, h, w]), ``size`` (log box width/height in map cells, [B, 2, h, w]),
    ``offset`` (sub-cell centre offset [B, 2, h, w]), ``bins`` (logits [B, n_bins, h, w]) and
    ``resid`` (residual within each bin, in bin widths, [B, n_bins, h, w]).
    """

    def __init__(self, config: DetectorConfig | None = None) -> None:
        super().__init__()
        from seethrough_pgm.keypoints.model import KeypointNet, ModelConfig

        self.config = config = config or DetectorConfig()
        self.backbone = KeypointNet(ModelConfig(
            classes=((config.cls, ("center",)),), widths=config.widths, blocks=config.blocks,
            decoder=config.decoder, input_size=config.input_size))
        d = config.decoder
        self.size = _head(d, config.head, 2)
        self.offset = _head(d, config.head, 2)
        self.bins = _head(d, config.head, config.n_bins)
        self.resid = _head(d, config.head, config.n_bins)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        # The keypoint network's own forward; its decoder features are caught on the way out
        # of ``smooth`` (whatever the backbone's layout), its 1-channel head is the heatmap.
        feats = []
        hook = self.backbone.smooth.register_forward_hook(lambda m, i, o: feats.append(o))
        try:
            heat = self.backbone(x)
        finally:
            hook.remove()
        f = feats[-1]
        return {"heat": heat, "size": self.size(f), "offset": self.offset(f),
                "bins": self.bins(f), "resid": self.resid(f)}


# ------------------------------------------------------------------ data
@dataclass(frozen=True)
class DetectionData:
    """Images and chair boxes of a dataset at the network input size.

    Attributes
    ----------
    images : uint8 [N, h, w, 3]
        Letterboxed as the keypoint network's data (``keypoints.data.load_keypoint_data``).
    boxes : float32 [N, M, 4]
        Amodal boxes ``(x0, y0, x1, y1)`` in INPUT pixels (NaN rows: no object).
    alpha : float32 [N, M]
        Observation angle of each object (radians).
    bins : int8 [N, M]
        Occlusion bin index (0 low, 1 medium, 2 heavy; -1 none).
    image_sizes : int32 [N, 2]
    ratio : float32 [N]
    names : tuple of str
    """

    images: np.ndarray
    boxes: np.ndarray
    alpha: np.ndarray
    bins: np.ndarray
    image_sizes: np.ndarray
    ratio: np.ndarray
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, idx) -> DetectionData:
        from seethrough_pgm.keypoints.data import take_images

        return take_images(self, idx)


def _annotation_boxes(ann: dict, cls: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Amodal boxes (original px), observation angles and bins of one annotation's ``cls`` objects."""
    from seethrough_pgm.baselines.lift import observation_angle
    from seethrough_pgm.camera import Camera

    cam = Camera.from_dict(ann["camera"])
    objs = ann["scene"]["objects"]
    boxes, alphas, bins = [], [], []
    for o in ann["objects"]:
        so = objs[o["index"]]
        if so["class"] != cls or o.get("box_amodal") is None or not o.get("in_view", True):
            continue
        b = np.asarray(o["box_amodal"], float)
        c = np.array([0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])])
        boxes.append(b)
        alphas.append(float(observation_angle(cam, c, so["pose"]["theta"])))
        bins.append(("low", "medium", "heavy").index(o.get("occlusion_bin", "low")))
    return (np.array(boxes, float).reshape(-1, 4), np.array(alphas, float),
            np.array(bins, np.int8))


def load_detection_data(folders: str | Path | Sequence[str | Path], config: DetectorConfig | None = None,
                        cache_dir: str | Path | None = None, progress: bool = True) -> DetectionData:
    """Read ``seethrough synth`` dataset folders (images through the keypoint data loader).

    Cached as ``.npz`` under ``cache_dir`` (keyed on the files, their sizes and times).
    """
    from seethrough_pgm.keypoints.data import load_keypoint_data
    from seethrough_pgm.keypoints.model import ModelConfig

    config = config or DetectorConfig()
    if isinstance(folders, (str, Path)):
        folders = [folders]
    files = []
    for f in folders:
        d = Path(f)
        if not (d / "annotations").is_dir():
            raise ValueError(f"{d}: not a dataset folder (needs images/ and annotations/)")
        files.extend(sorted((d / "annotations").glob("*.json")))
    if not files:
        raise ValueError(f"no annotations found in {[str(f) for f in folders]}")
    key = hashlib.sha1(json.dumps([config.cls, list(config.input_size),
                                   [(str(a), a.stat().st_size, a.stat().st_mtime_ns) for a in files]]
                                  ).encode()).hexdigest()[:16]
    cache = Path(cache_dir) / f"detdata_{key}.npz" if cache_dir else None
    if cache is not None and cache.is_file():
        z = np.load(cache, allow_pickle=False)
        return DetectionData(z["images"], z["boxes"], z["alpha"], z["bins"], z["image_sizes"],
                             z["ratio"], tuple(str(n) for n in z["names"]))
    kp = load_keypoint_data(folders, ModelConfig(input_size=config.input_size), None, progress=progress)
    per = []
    for n, a in enumerate(files):
        b, al, bi = _annotation_boxes(json.loads(a.read_text()), config.cls)
        r = float(kp.ratio[n])
        per.append(((b + 0.5) * r - 0.5, al, bi))
    M = max(1, max(len(p[1]) for p in per))
    N = len(files)
    boxes = np.full((N, M, 4), np.nan, np.float32)
    alpha = np.full((N, M), np.nan, np.float32)
    bins = np.full((N, M), -1, np.int8)
    for n, (b, al, bi) in enumerate(per):
        boxes[n, : len(al)] = b
        alpha[n, : len(al)] = al
        bins[n, : len(al)] = bi
    data = DetectionData(kp.images, boxes, alpha, bins, kp.image_sizes, kp.ratio, kp.names)
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(".tmp.npz")
        np.savez(tmp, images=data.images, boxes=boxes, alpha=alpha, bins=bins,
                 image_sizes=data.image_sizes, ratio=data.ratio, names=np.array(data.names))
        tmp.replace(cache)
    return data


# ------------------------------------------------------------------ targets and loss
def _to_map(xy: np.ndarray) -> np.ndarray:
    return (xy + 0.5) / 4.0 - 0.5  # input pixels -> stride-4 map pixels (centres at integers)


def detection_targets(boxes: np.ndarray, alpha: np.ndarray, map_shape: tuple[int, int],
                      n_bins: int) -> dict[str, torch.Tensor]:
    """Training targets from boxes ``[B, M, 4]`` (input px, NaN = none) and ``alpha [B, M]``.

    Objects whose centre falls outside the map are dropped (as CenterNet does). Returns the
    centre heatmap ``heat [B, 1, h, w]`` (Gaussian per object, sigma growing with the box, the
    maximum over objects) and, per kept object, its batch index ``b``, cell index ``cell``,
    ``size`` (log w, log h in map cells), ``offset``, angle ``bin`` and ``resid``; and the
    dense regression cells (``dense_b``, ``dense_cell``, ``dense_obj`` index into the kept
    objects, ``dense_w`` the Gaussian weight).
    """
    h, w = map_shape
    B, M = alpha.shape
    c = _to_map(0.5 * (boxes[..., :2] + boxes[..., 2:]))
    wh = (boxes[..., 2:] - boxes[..., :2]) / 4.0
    ok = np.all(np.isfinite(boxes), -1) & np.isfinite(alpha)
    with np.errstate(invalid="ignore"):
        ci = np.round(c)
        ok &= (ci[..., 0] >= 0) & (ci[..., 0] < w) & (ci[..., 1] >= 0) & (ci[..., 1] < h)
        ok &= np.all(wh > 0.25, -1)
    sig = np.maximum(0.8, 0.12 * np.sqrt(np.prod(np.where(ok[..., None], wh, 1.0), -1)))
    ys, xs = np.arange(h, dtype=np.float32), np.arange(w, dtype=np.float32)
    cc = np.where(ok[..., None], c, -1e4)
    g = np.exp(-((xs[None, None, None, :] - cc[..., 0, None, None]) ** 2
                 + (ys[None, None, :, None] - cc[..., 1, None, None]) ** 2)
               / (2 * sig[..., None, None] ** 2))
    heat = g.max(1) if M else np.zeros((B, h, w))
    bi, mi = np.nonzero(ok)
    cxy = ci[bi, mi].astype(int)
    bw = 2 * np.pi / n_bins
    a = alpha[bi, mi].astype(float)
    k = np.floor((a + np.pi) / bw).astype(int) % n_bins
    centre = -np.pi + (k + 0.5) * bw
    resid = (np.mod(a - centre + np.pi, 2 * np.pi) - np.pi) / bw
    # exact peak at the centre cell (the Gaussian of a sub-cell centre is < 1 there)
    heat[bi, cxy[:, 1], cxy[:, 0]] = 1.0
    # dense regression (TTFNet): every cell where an object's Gaussian exceeds DENSE_MIN and
    # is the largest there regresses that object's size and angle, weighted by the Gaussian
    lut = np.full((B, max(M, 1)), -1)
    lut[bi, mi] = np.arange(len(bi))
    if M:
        owner = g.argmax(1)
        gmax = np.take_along_axis(g, owner[:, None], 1)[:, 0]
        db, dy, dx = np.nonzero(gmax > DENSE_MIN)
        dk = lut[db, owner[db, dy, dx]]
        keep = dk >= 0
        db, dy, dx, dk = db[keep], dy[keep], dx[keep], dk[keep]
        dw = gmax[db, dy, dx]
    else:
        db = dy = dx = dk = np.zeros(0, int)
        dw = np.zeros(0)
    return {
        "dense_b": torch.from_numpy(db.astype(np.int64)),
        "dense_cell": torch.from_numpy((dy * w + dx).astype(np.int64)),
        "dense_obj": torch.from_numpy(dk.astype(np.int64)),
        "dense_w": torch.from_numpy(dw.astype(np.float32)),
        "heat": torch.from_numpy(heat[:, None].astype(np.float32)),
        "b": torch.from_numpy(bi.astype(np.int64)),
        "cell": torch.from_numpy((cxy[:, 1] * w + cxy[:, 0]).astype(np.int64)),
        "size": torch.from_numpy(np.log(wh[bi, mi]).astype(np.float32)),
        "offset": torch.from_numpy((c[bi, mi] - cxy).astype(np.float32)),
        "bin": torch.from_numpy(k.astype(np.int64)),
        "resid": torch.from_numpy(resid.astype(np.float32)),
    }


def _gather(t: torch.Tensor, b: torch.Tensor, cell: torch.Tensor) -> torch.Tensor:
    """``t [B, C, h, w]`` at (b, cell) -> ``[n, C]``."""
    B, C = t.shape[:2]
    return t.reshape(B, C, -1)[b, :, cell]


def detection_loss(out: dict[str, torch.Tensor], tgt: dict[str, torch.Tensor],
                   weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
                   ) -> tuple[torch.Tensor, dict[str, float]]:
    """Focal loss on the centres + L1 offset (centre cell) + L1 size, CE bins and L1 residual
    over each object's Gaussian area (TTFNet's dense regression; centre cells only where the
    targets carry no dense cells)."""
    from seethrough_pgm.keypoints.train import quality_focal_loss

    l_heat = quality_focal_loss(out["heat"], tgt["heat"])
    n = len(tgt["b"])
    if n == 0:
        z = out["size"].sum() * 0.0
        return l_heat + z, {"heat": float(l_heat.detach()), "size": 0.0, "offset": 0.0, "angle": 0.0}
    b, cell = tgt["b"], tgt["cell"]
    l_off = F.l1_loss(_gather(out["offset"], b, cell), tgt["offset"])
    if "dense_b" in tgt and len(tgt["dense_b"]):
        # size and angle over each object's Gaussian area (TTFNet), weights normalised per batch
        db, dc, k = tgt["dense_b"], tgt["dense_cell"], tgt["dense_obj"]
        wt = tgt["dense_w"] / tgt["dense_w"].sum()
    else:
        db, dc, k = b, cell, torch.arange(n)
        wt = torch.full((n,), 1.0 / n)
    l_size = (wt * (_gather(out["size"], db, dc) - tgt["size"][k]).abs().mean(1)).sum()
    logits = _gather(out["bins"], db, dc)
    l_bin = (wt * F.cross_entropy(logits, tgt["bin"][k], reduction="none")).sum()
    res = _gather(out["resid"], db, dc).gather(1, tgt["bin"][k][:, None])[:, 0]
    l_res = (wt * (res - tgt["resid"][k]).abs()).sum()
    w = weights
    total = w[0] * l_heat + w[1] * l_size + w[2] * l_off + w[3] * (l_bin + l_res)
    return total, {"heat": float(l_heat.detach()), "size": float(l_size.detach()),
                   "offset": float(l_off.detach()), "angle": float((l_bin + l_res).detach())}


@torch.no_grad()
def decode(out: dict[str, torch.Tensor], threshold: float = 0.3, k: int = 30
           ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Detections per image: ``(boxes [n, 4] input px, scores [n], alpha [n])``.

    Peaks are 3x3 local maxima of the sigmoid heatmap above ``threshold`` (CenterNet's
    max-pool NMS), at most ``k`` per image.
    """
    heat = torch.sigmoid(out["heat"][:, 0])
    B, h, w = heat.shape
    peak = F.max_pool2d(heat[:, None], 3, 1, 1)[:, 0] == heat
    scores = torch.where(peak, heat, torch.zeros_like(heat)).reshape(B, -1)
    kk = min(k, h * w)
    top, idx = scores.topk(kk, 1)
    n_bins = out["bins"].shape[1]
    bw = 2 * math.pi / n_bins
    res = []
    for b in range(B):
        keep = top[b] >= threshold
        cell = idx[b][keep]
        sc = top[b][keep].numpy()
        bb = torch.full_like(cell, b)
        size = torch.exp(_gather(out["size"], bb, cell)).numpy() * 4.0
        off = _gather(out["offset"], bb, cell).numpy()
        cx = (cell % w).numpy() + off[:, 0]
        cy = (cell // w).numpy() + off[:, 1]
        cxy = (np.stack([cx, cy], 1) + 0.5) * 4.0 - 0.5  # map -> input pixels
        boxes = np.concatenate([cxy - size / 2, cxy + size / 2], 1)
        kb = _gather(out["bins"], bb, cell).argmax(1)
        r = _gather(out["resid"], bb, cell).gather(1, kb[:, None])[:, 0].numpy()
        alpha = -math.pi + (kb.numpy() + 0.5 + np.clip(r, -0.5, 0.5)) * bw
        alpha = np.mod(alpha + math.pi, 2 * math.pi) - math.pi
        res.append((boxes.astype(float), sc.astype(float), alpha.astype(float)))
    return res


# ------------------------------------------------------------------ evaluation (2D)
def _match_2d(dets, gt_boxes, gt_alpha, gt_bins, iou: float = 0.5, tau_deg: float = 30.0):
    """Per-threshold counts of (box IoU >= iou and angle < tau) matches, greedy by score."""
    from seethrough_pgm.baselines.lift import box_iou2d

    rows = []  # (score, correct)
    n_gt = {"all": 0, "low": 0}
    hit_gt = []
    for (boxes, scores, alpha), gb, ga, gbin in zip(dets, gt_boxes, gt_alpha, gt_bins, strict=True):
        ok = np.all(np.isfinite(gb), 1)
        gb, ga, gbin = gb[ok], ga[ok], gbin[ok]
        n_gt["all"] += len(gb)
        n_gt["low"] += int((gbin == 0).sum())
        order = np.argsort(-scores)
        used = np.zeros(len(gb), bool)
        J = box_iou2d(boxes, gb) if len(gb) and len(boxes) else np.zeros((len(boxes), len(gb)))
        for i in order:
            c = False
            if len(gb):
                j = int(np.argmax(np.where(used, -1, J[i])))
                d = abs((alpha[i] - ga[j] + np.pi) % (2 * np.pi) - np.pi)
                if not used[j] and J[i, j] >= iou and d < np.deg2rad(tau_deg):
                    used[j] = True
                    c = True
                    hit_gt.append((scores[i], int(gbin[j])))
            rows.append((scores[i], c))
    return rows, n_gt, hit_gt


def evaluate_2d(model: CenterNet, data: DetectionData, thresholds=(0.2, 0.3, 0.4, 0.5, 0.6),
                batch_size: int = 32) -> dict:
    """Box+angle precision/recall/F1 (IoU2D >= 0.5, angle < 30 deg) on ``data`` per threshold."""
    model.eval()
    dets = []
    with torch.no_grad():
        for s in range(0, len(data), batch_size):
            x = torch.from_numpy(data.images[s: s + batch_size]).permute(0, 3, 1, 2)
            out = model(_normalise(x))
            dets.extend(decode(out, min(thresholds)))
    rows, n_gt, hits = _match_2d(dets, data.boxes, data.alpha, data.bins)
    sc = np.array([r[0] for r in rows])
    corr = np.array([r[1] for r in rows], bool)
    hs = np.array([h[0] for h in hits])
    hb = np.array([h[1] for h in hits])
    out = {}
    for t in thresholds:
        keep = sc >= t
        tp = int(corr[keep].sum())
        p = tp / keep.sum() if keep.sum() else 0.0
        r = tp / n_gt["all"] if n_gt["all"] else 0.0
        r_low = int(((hs >= t) & (hb == 0)).sum()) / n_gt["low"] if n_gt["low"] else 0.0
        f = 2 * p * r / (p + r) if p + r else 0.0
        out[f"{t:.2f}"] = {"precision": round(p, 4), "recall": round(r, 4), "f1": round(f, 4),
                           "recall_low": round(r_low, 4), "n_det": int(keep.sum())}
    best = max(out, key=lambda k: out[k]["f1"])
    return {"by_threshold": out, "threshold": float(best), "f1": out[best]["f1"], "n_gt": n_gt}


def _normalise(x: torch.Tensor) -> torch.Tensor:
    from seethrough_pgm.keypoints.model import KeypointNet

    return KeypointNet.normalise(x)


# ------------------------------------------------------------------ training
@dataclass(frozen=True)
class DetectorTrainConfig:
    """Hyper-parameters of a detector training run (stored in the checkpoint).

    ``total_images`` is the whole run's budget (images seen; the learning-rate schedule spans
    it across resumed invocations); ``minutes`` bounds one invocation.
    """

    total_images: int = 60000
    minutes: float | None = None
    batch_size: int = 16
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    ema: float = 0.998
    seed: int = 0
    threads: int = 1
    eval_every: int = 3000
    val_fraction: float = 0.1
    augment: dict = field(default_factory=dict)


def train_detector(data, out: str | Path, config: DetectorTrainConfig,
                   model_config: DetectorConfig | None = None, *, val=None,
                   checkpoint: str | Path | None = None, cache_dir: str | Path | None = None,
                   fresh: bool = False, command: str | None = None, progress: bool = True,
                   log: Callable[[str], None] = print) -> dict:
    """Train (or resume) the CenterNet baseline; writes the best weights to ``out``.

    Resumable: the checkpoint (default ``<out>.ckpt``) holds model, EMA, optimiser, RNG
    states, images seen and history; the same command continues where it stopped (the
    training folders may grow between invocations: each epoch draws a fresh permutation).
    SIGTERM finishes the step, checkpoints and returns.
    """
    from tqdm import tqdm

    from seethrough_pgm.keypoints.train import (
        TrainConfig,
        _augment,
        _split_folders,
        optimizer_step,
        restore_state,
        resume_state,
    )

    out = Path(out)
    ckpt_path, state = resume_state(out, checkpoint, fresh)
    if state is not None:
        model_config = DetectorConfig.from_dict(state["model_config"])
    mcfg = model_config or DetectorConfig()
    torch.set_num_threads(int(config.threads))

    tr_dirs, va_dirs = _split_folders(data)
    va_dirs = va_dirs or []
    if val is not None:
        va_dirs = [Path(v) for v in ([val] if isinstance(val, (str, Path)) else val)]
    full = load_detection_data(tr_dirs, mcfg, cache_dir, progress=progress)
    if va_dirs:
        tdata, vdata = full, load_detection_data(va_dirs, mcfg, cache_dir, progress=progress)
    else:
        order = np.random.default_rng(config.seed).permutation(len(full))
        nv = max(1, int(round(config.val_fraction * len(full))))
        vdata, tdata = full.subset(np.sort(order[:nv])), full.subset(np.sort(order[nv:]))

    torch.manual_seed(config.seed)
    model, ema = CenterNet(mcfg), CenterNet(mcfg)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    hist: list[dict] = []
    best: dict = {"f1": -1.0}
    steps = seen = 0
    seconds = 0.0
    next_eval = config.eval_every
    if state is not None:
        restore_state(state, model, ema, opt, rng)
        hist, best = state["history"], state["best"]
        steps, seen, seconds = state["steps"], state["seen"], state["train_seconds"]
        next_eval = state.get("next_eval", seen + config.eval_every)
        log(f"resuming from {ckpt_path}: {seen} images seen, {seconds / 60:.1f} min trained")
    else:
        ema.load_state_dict(model.state_dict())
    for p in ema.parameters():
        p.requires_grad_(False)

    aug = TrainConfig(**config.augment) if config.augment else TrainConfig()
    bs = min(config.batch_size, len(tdata))
    n_par = sum(p.numel() for p in model.parameters())
    log(f"detector: {n_par / 1e6:.2f} M parameters; train {len(tdata)} images, val {len(vdata)}; "
        f"budget {config.total_images} images, {seen} seen")

    def step(idx: np.ndarray, lr: float) -> dict:
        model.train()
        B = len(idx)
        bx = tdata.boxes[idx]
        pts = np.stack([bx[..., :2], bx[..., 2:]], 2)  # [B, M, 2 corners, 2]
        x, p2 = _augment(tdata.images[idx], pts, aug, rng, [0, 1])
        p2 = p2.numpy().astype(float)
        flipped = p2[..., 0, 0] > p2[..., 1, 0]  # the augmentation mirrors x when it flips
        nb = np.concatenate([np.minimum(p2[..., 0, :], p2[..., 1, :]),
                             np.maximum(p2[..., 0, :], p2[..., 1, :])], -1)
        al = np.where(flipped, -tdata.alpha[idx], tdata.alpha[idx])
        tgt = detection_targets(nb, al.reshape(B, -1), mcfg.map_shape, mcfg.n_bins)
        o = model(_normalise(x))
        loss, parts = detection_loss(o, tgt)
        optimizer_step(model, ema, opt, loss, lr, config.ema, steps)
        parts["loss"] = float(loss.detach())
        return parts

    def lr_at() -> float:
        warm = min(1.0, (steps + 1) / max(1, config.warmup_steps))
        prog = min(1.0, seen / max(1, config.total_images))
        return config.lr * warm * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * prog)))

    def save_ckpt() -> None:
        # plain numbers only: the file must load with weights_only=True
        with atomic_path(ckpt_path) as tmp:
            torch.save({"model": model.state_dict(), "ema": ema.state_dict(), "opt": opt.state_dict(),
                        "rng": _plain(rng.bit_generator.state), "torch_rng": torch.get_rng_state(),
                        "history": _plain(hist), "best": _plain(best), "steps": steps, "seen": seen,
                        "train_seconds": seconds, "next_eval": next_eval,
                        "model_config": mcfg.to_dict(), "train_config": _plain(asdict(config))}, tmp)

    def evaluate_and_save(losses: list) -> None:
        nonlocal best
        tv = time.perf_counter()
        m = evaluate_2d(ema, vdata)
        rec = {"seen": seen, "steps": steps, "train_minutes": round(seconds / 60, 2),
               "loss": float(np.mean([r["loss"] for r in losses])) if losses else None,
               "threshold": m["threshold"], "val_f1": m["f1"],
               "val": m["by_threshold"][f"{m['threshold']:.2f}"]}
        hist.append(rec)
        log(f"{seen} images: loss {rec['loss'] if rec['loss'] is None else round(rec['loss'], 4)}, "
            f"val box+angle F1 {m['f1']:.3f} @ {m['threshold']:.2f} {rec['val']} "
            f"[{time.perf_counter() - tv:.0f} s]")
        if m["f1"] > best["f1"]:
            best = {"f1": m["f1"], "seen": seen, "threshold": m["threshold"]}
            meta = {
                "command": command, "train_seed": config.seed,
                "data": [str(d) for d in tr_dirs], "val_data": [str(d) for d in va_dirs] or "held-out fraction",
                "data_seeds": _dataset_seeds(tr_dirs + va_dirs),
                "threshold": m["threshold"], "images_seen": seen, "steps": steps,
                "train_minutes": round(seconds / 60, 2), "threads": int(config.threads),
                "n_train": len(tdata), "n_val": len(vdata), "validation": m,
                "model_config": mcfg.to_dict(),
                "train_config": {k: v for k, v in asdict(config).items()},
            }
            save_weights(out, ema, mcfg, meta)
            log(f"  new best -> {out}")

    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    old = signal.signal(signal.SIGTERM, on_signal)
    budget_s = config.minutes * 60 if config.minutes else None
    t0 = time.perf_counter()
    s0 = seconds
    bar = tqdm(total=config.total_images, initial=min(seen, config.total_images), desc="train-detector",
               unit="img", disable=not progress, file=sys.stderr, mininterval=5.0, ncols=110)
    losses: list[dict] = []
    try:
        while seen < config.total_images and not stop["flag"]:
            order = rng.permutation(len(tdata))
            for i in range(0, len(order) - bs + 1, bs):
                if stop["flag"] or seen >= config.total_images:
                    break
                if budget_s is not None and time.perf_counter() - t0 >= budget_s:
                    stop["flag"] = True
                    break
                parts = step(np.sort(order[i: i + bs]), lr_at())
                losses.append(parts)
                steps += 1
                seen += bs
                seconds = s0 + time.perf_counter() - t0
                bar.update(bs)
                if steps % 5 == 0:
                    ll = losses[-50:]
                    bar.set_postfix_str(" ".join(f"{k} {np.mean([r[k] for r in ll]):.3f}"
                                                 for k in ("heat", "size", "angle")))
                if seen >= next_eval:
                    evaluate_and_save(losses)
                    losses = []
                    next_eval = seen + config.eval_every
                    save_ckpt()
        if losses:
            evaluate_and_save(losses)
        save_ckpt()
    finally:
        bar.close()
        signal.signal(signal.SIGTERM, old)
    return {"history": hist, "best": best, "checkpoint": str(ckpt_path), "out": str(out),
            "seen": seen}


def _dataset_seeds(folders: Sequence[Path]) -> list:
    from seethrough_pgm.keypoints.train import _dataset_seeds as kp_seeds

    return kp_seeds(list(folders))


def _plain(obj):
    """``obj`` with numpy scalars turned into Python ones (JSON round trip), so the files load
    with ``torch.load(weights_only=True)``."""
    return json.loads(json.dumps(obj, default=lambda v: v.item() if hasattr(v, "item") else str(v)))


def save_weights(path: str | Path, model: CenterNet, config: DetectorConfig, meta: dict) -> None:
    """Float16 state dict + config + meta (``.pt``) and the meta as ``.json`` beside it."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    with atomic_path(p) as tmp:
        torch.save({"config": config.to_dict(), "ema": sd, "meta": _plain(meta)}, tmp)
    write_text(p.with_suffix(".json"), json.dumps(_plain(meta), indent=1, sort_keys=True) + "\n")


# ------------------------------------------------------------------ inference
class CenterNetDetector:
    """The ``detector`` baseline: ``predict(image, camera) -> SceneMockup``.

    Parameters
    ----------
    model : CenterNet
        Trained network (put in eval mode).
    threshold : float
        Centre-heatmap threshold (default: the validation-chosen one in the weights' meta).
    object_class : ObjectClass, optional
        The class lifted to; default: the shipped chair class.
    lift_model : str, optional
        Id of the model every detection is lifted to (``synth.models.model_from_id``); default:
        the database model of ``object_class`` whose keypoints lie nearest the template mean.
        :meth:`load` takes it from the weights' meta (``"lift_model"``), and for the shipped
        weights it is :data:`SHIPPED_LIFT_MODEL`.
    fit_scale : bool
        Fit the scale with the position (prior sigma ``scale_sigma`` on ``log s``).
    nms_iou : float
        2D non-maximum suppression of the decoded boxes.
    meta : dict
    """

    name = "detector"

    def __init__(self, model: CenterNet, threshold: float = 0.3, object_class=None,
                 fit_scale: bool = True, scale_sigma: float = 0.1, nms_iou: float = 0.6,
                 max_detections: int = 30, meta: dict | None = None, lift_model: str | None = None) -> None:
        from seethrough_pgm.baselines.lift import hull_points
        from seethrough_pgm.synth.models import model_from_id

        self.model = model.eval()
        self.config = model.config
        self.threshold = float(threshold)
        self.fit_scale = bool(fit_scale)
        self.scale_sigma = float(scale_sigma)
        self.nms_iou = float(nms_iou)
        self.max_detections = int(max_detections)
        self.meta = dict(meta or {})
        if object_class is None:
            from seethrough_pgm.objects import ObjectClass

            object_class = ObjectClass.load(self.config.cls, priors=False)
        self.object_class = object_class
        if lift_model is None:
            tpl = object_class.template
            # nearest the mean in keypoint space (metres), not in PCA space: the pick then does
            # not depend on how many components the template keeps
            db = tpl.database_
            idx = int(np.argmin(np.linalg.norm((db - tpl.mean_).reshape(len(db), -1), axis=1)))
            ids = tpl.database_ids_ if getattr(tpl, "database_ids_", None) else object_class.model_ids
            lift_model = str(ids[idx])
        self.model_id = str(lift_model)
        self.mesh_model = model_from_id(self.model_id)
        self.hull = hull_points(self.mesh_model.vertices)

    @classmethod
    def load(cls, path: str | Path, **kwargs) -> CenterNetDetector:
        """Weights written by ``seethrough train-detector`` (or its checkpoint)."""
        from seethrough_pgm.keypoints.detector import safe_torch_load

        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no detector weights there")
        # weights_only: a crafted file must not run code while it is read
        blob = safe_torch_load(p, "detector weights file")
        if not isinstance(blob, dict) or not ({"config", "model_config"} & set(blob)):
            raise ValueError(f"{p}: not a detector weights file (no config)")
        try:
            config = DetectorConfig.from_dict(blob.get("config") or blob["model_config"])
            model = CenterNet(config)
            sd = blob.get("ema") or blob["model"]
            model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in sd.items()})
            meta = dict(blob.get("meta", {}))
        except Exception as exc:  # noqa: BLE001 - a readable file of the wrong content
            raise ValueError(f"{p}: not a usable detector weights file ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0][:200] if str(exc) else ''})") from None
        kwargs.setdefault("threshold", float(meta.get("threshold", 0.3)))
        if "lift_model" in meta:
            kwargs.setdefault("lift_model", str(meta["lift_model"]))
        elif p.resolve() == DEFAULT_WEIGHTS.resolve():
            kwargs.setdefault("lift_model", SHIPPED_LIFT_MODEL)
        return cls(model, meta=meta, **kwargs)

    @classmethod
    def load_default(cls, **kwargs) -> CenterNetDetector:
        """The shipped weights (``seethrough_pgm/data/baselines/detector.pt``)."""
        if not DEFAULT_WEIGHTS.is_file():
            raise FileNotFoundError(f"shipped detector weights missing at {DEFAULT_WEIGHTS}; "
                                    "train them with `seethrough train-detector`")
        return cls.load(DEFAULT_WEIGHTS, **kwargs)

    @torch.no_grad()
    def detect(self, image) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(boxes [n, 4] in image pixels, scores [n], alpha [n])`` after NMS."""
        from PIL import Image

        from seethrough_pgm.baselines.lift import nms
        from seethrough_pgm.keypoints.data import _letterbox
        from seethrough_pgm.keypoints.detector import as_rgb_uint8

        a = as_rgb_uint8(image)
        boxed, r, _ = _letterbox(Image.fromarray(a), self.config.input_size)
        x = torch.from_numpy(boxed).permute(2, 0, 1)[None]
        boxes, scores, alpha = decode(self.model(_normalise(x)), self.threshold, self.max_detections)[0]
        boxes = (boxes + 0.5) / r - 0.5
        keep = nms(boxes, scores, self.nms_iou)
        return boxes[keep], scores[keep], alpha[keep]

    def predict(self, image, camera):
        """The scene mockup of one image (``SeeThrough.predict``'s signature)."""
        from seethrough_pgm.baselines.lift import world_azimuth
        from seethrough_pgm.keypoints.detector import as_rgb_uint8

        img = as_rgb_uint8(image)
        H, W = img.shape[:2]
        if (W, H) != tuple(camera.size):
            raise ValueError(f"image is {W}x{H} but the camera is {camera.width}x{camera.height}")
        t = time.perf_counter()
        boxes, scores, alpha = self.detect(img)
        t_det = time.perf_counter() - t
        centres = 0.5 * (boxes[:, :2] + boxes[:, 2:])
        theta = world_azimuth(camera, centres, alpha) if len(boxes) else np.zeros(0)
        dets = [(boxes[i], float(scores[i]), float(theta[i]), self.mesh_model, self.hull)
                for i in range(len(boxes))]
        return lift_detections(dets, camera, self.object_class, method=self.name,
                               fit_scale=self.fit_scale, scale_sigma=self.scale_sigma,
                               timings={"detect": t_det},
                               info={"threshold": self.threshold, "model_id": self.model_id})


def lift_detections(dets, camera, object_class, *, method: str, fit_scale: bool,
                    scale_sigma: float = 0.1, timings: dict | None = None, info: dict | None = None,
                    max_rms_frac: float = 0.5):
    """Detections ``(box, score, theta, ObjectModel, hull points)`` -> ``SceneMockup``.

    A detection whose fit fails (box above the horizon, object behind the camera) or leaves
    a residual above ``max_rms_frac`` of its box height is dropped (counted in
    ``inference["dropped"]``).
    """
    from seethrough_pgm.baselines.lift import fit_box
    from seethrough_pgm.geometry import object_to_world
    from seethrough_pgm.mockup import MockupObject, SceneMockup
    from seethrough_pgm.schema import Pose

    t = time.perf_counter()
    objs, dropped = [], 0
    names = object_class.keypoint_names
    for box, score, theta, m, hull in dets:
        f = fit_box(camera, hull, theta, box, fit_scale=fit_scale, scale_sigma=scale_sigma)
        if not f.ok or f.rms_px > max_rms_frac * max(1.0, box[3] - box[1]):
            dropped += 1
            continue
        w, h, d = m.dims
        kp = object_to_world(m.keypoints_of(names), f.x, f.z, f.theta, f.s) \
            if set(names) <= set(m.keypoint_names) else None
        objs.append(MockupObject(
            cls=object_class.name, pose=Pose(f.x, f.z, f.theta, f.s), dims=(w, h, d),
            model_id=m.model_id, score=float(np.clip(score, 0.0, 1.0)),
            box=np.array([f.x, f.z, f.s * w / 2, f.s * d / 2, f.theta, 0.0, f.s * h]),
            iteration=1, keypoints_3d=kp))
    tm = dict(timings or {})
    tm["lift"] = time.perf_counter() - t
    inf = {"method": method, "detections": len(dets), "dropped": dropped,
           "candidates": {object_class.name: len(dets)},
           "timings": {k: round(v, 4) for k, v in tm.items()}, **(info or {})}
    return SceneMockup(tuple(objs), camera=camera, inference=inf)
