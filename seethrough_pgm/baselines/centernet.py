"""The detector baseline's network, data and loss: CenterNet heads on the keypoint network.

:class:`CenterNet` predicts, per chair, its 2D (amodal) box centre as a heatmap peak, the box's
size, the sub-cell offset of the centre, and the observation angle ``alpha`` as bins plus a
residual per bin (see :mod:`seethrough_pgm.baselines.detector`, which lifts its detections to
3D, and :mod:`seethrough_pgm.baselines.detector_train`, which trains it). Every name here is
also importable from :mod:`seethrough_pgm.baselines.detector`.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from seethrough_pgm.baselines.lift import observation_angle
from seethrough_pgm.keypoints.data import ImageRecords, load_keypoint_data
from seethrough_pgm.keypoints.model import KeypointNet, ModelConfig
from seethrough_pgm.keypoints.train import quality_focal_loss
from seethrough_pgm.world.camera import Camera

__all__ = [
    "DetectorConfig",
    "DetectionData",
    "CenterNet",
    "load_detection_data",
    "detection_targets",
    "detection_loss",
    "decode",
]

#: Cells whose target Gaussian exceeds this regress size and angle (dense regression).
DENSE_MIN = 0.3


def _kp_defaults():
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

def _normalise(x: torch.Tensor) -> torch.Tensor:
    return KeypointNet.normalise(x)


# ------------------------------------------------------------------ data
@dataclass(frozen=True)
class DetectionData(ImageRecords):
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


def _annotation_boxes(ann: dict, cls: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Amodal boxes (original px), observation angles and bins of one annotation's ``cls`` objects."""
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
