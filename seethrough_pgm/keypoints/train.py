"""Training of the keypoint network on synthetic renders.

Targets are :func:`~seethrough_pgm.keypoints.maps.keypoint_maps` Gaussians at every keypoint
inside (or near) the image, visible AND occluded (the paper's point: the network should still
respond to hidden ones), the maximum over objects per channel. The loss is a quality focal
loss on sigmoid maps (binary cross-entropy with soft targets, modulated by ``|y - p|^2``),
normalised by the number of keypoints, which copes with the sparse targets far better than
plain MSE when training from scratch.

Augmentation (on top of the renderer's domain randomisation): random zoom/shift and
horizontal flips with left/right channels swapped (one ``grid_sample``), colour jitter,
greyscale, blur, sensor noise and JPEG re-encoding.

A run is resumable: the checkpoint holds model, EMA weights, optimiser, RNG states, progress
and history; running the same command again continues where it stopped.
"""

from __future__ import annotations

import io
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.nn import functional as F
from tqdm import tqdm

from seethrough_pgm.atomic import atomic_path, write_text

from .data import KeypointData, load_keypoint_data
from .detector import safe_torch_load
from .evaluate import choose_threshold, f1_score, format_metrics, keypoint_metrics
from .maps import Heatmaps, keypoint_maps, stride_transform
from .model import KeypointNet, ModelConfig, count_parameters
from .peaks import peaks as extract_peaks

__all__ = [
    "TrainConfig",
    "train",
    "evaluate_model",
    "flip_permutation",
    "make_targets",
    "quality_focal_loss",
    "pick_threads",
    "save_weights",
    "optimizer_step",
]

#: How validation scores a model: F1 of precision and all-keypoint recall at its best threshold.
SCORE_RULE = "f1"
THRESHOLDS = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6)


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation settings shared by every trainer (``_augment`` reads them): zoom range,
    horizontal flips, JPEG and blur probabilities, noise, grey images."""

    zoom: tuple[float, float] = (0.8, 1.3)
    flip: bool = True
    jpeg_p: float = 0.3
    blur_p: float = 0.3
    noise_max: float = 0.04
    grey_p: float = 0.05


@dataclass(frozen=True)
class TrainConfig(AugmentConfig):
    """Hyper-parameters of a training run (all of them go into the checkpoint)."""

    epochs: int | None = None
    minutes: float | None = None
    batch_size: int = 16
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    sigma: float = 1.0  # target Gaussian sigma in MAP pixels (stride 4: 4 input pixels)
    ema: float = 0.998
    seed: int = 0
    threads: int | None = None  # None: measure 1 vs 2
    val_fraction: float = 0.1
    min_precision: float | None = None  # None: the threshold of best F1 (see choose_threshold)
    nms_radius: float = 8.0  # image pixels at 320 px width
    extra: dict = field(default_factory=dict)


def flip_permutation(channels: Sequence[str], classes: Sequence[str] | None = None) -> list[int]:
    """Channel permutation for a horizontal flip: ``*_left`` <-> ``*_right`` of the same class."""
    classes = list(classes) if classes is not None else [""] * len(channels)
    key = {(c, n): i for i, (c, n) in enumerate(zip(classes, channels, strict=True))}
    perm = []
    for c, n in zip(classes, channels, strict=True):
        if "left" in n:
            m = n.replace("left", "right")
        elif "right" in n:
            m = n.replace("right", "left")
        else:
            m = n
        perm.append(key.get((c, m), key[(c, n)]))
    return perm


def make_targets(points: torch.Tensor, map_shape: tuple[int, int], sigma: float) -> torch.Tensor:
    """Targets ``[B, C, h, w]`` from input-pixel points ``[B, M, C, 2]`` (NaN = absent)."""
    p = points.numpy()
    mp = (p + 0.5) / 4.0 - 0.5  # input pixels -> stride-4 map pixels
    t = keypoint_maps(mp, map_shape, sigma)  # [B, M, C, h, w]
    return torch.from_numpy(t.max(axis=1) if t.shape[1] else t.sum(axis=1))


def quality_focal_loss(logits: torch.Tensor, target: torch.Tensor, beta: float = 2.0):
    """Sum of ``|y - p|^beta * BCE(p, y)`` divided by the number of keypoint peaks."""
    p = torch.sigmoid(logits)
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    loss = (target - p).abs().pow(beta) * bce
    n = (target > 0.6).sum().clamp(min=1)
    return loss.sum() / n


# ------------------------------------------------------------------ augmentation
def warp_points(points, fx, s, tx, ty, w: int, h: int, flip, perm) -> np.ndarray:
    """Keypoints ``[B, N, K, 2]`` (pixels) moved as ``affine_grid`` moves the image: scale
    ``s``, horizontal flip ``fx`` (+-1), shift ``(tx, ty)`` in normalised units; flipped images
    swap left and right keypoints (``perm``)."""
    pts = points.astype(np.float64)
    xn = (2 * pts[..., 0] + 1) / w - 1
    yn = (2 * pts[..., 1] + 1) / h - 1
    xo = fx[:, None, None] * s[:, None, None] * (xn - tx[:, None, None])
    yo = s[:, None, None] * (yn - ty[:, None, None])
    pts = np.stack([((xo + 1) * w - 1) / 2, ((yo + 1) * h - 1) / 2], -1)
    if flip.any():
        pts[flip] = pts[flip][:, :, perm]
    return pts


def _augment(
    imgs_u8: np.ndarray,
    points: np.ndarray,
    cfg: TrainConfig,
    rng: np.random.Generator,
    perm: list[int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """A training batch: float images ``[B, 3, h, w]`` in [0, 1] and points ``[B, M, C, 2]``."""
    B, h, w, _ = imgs_u8.shape
    imgs = imgs_u8.copy()
    for b in np.nonzero(rng.random(B) < cfg.jpeg_p)[0]:
        buf = io.BytesIO()
        Image.fromarray(imgs[b]).save(buf, format="JPEG", quality=int(rng.integers(25, 90)))
        buf.seek(0)
        imgs[b] = np.asarray(Image.open(buf).convert("RGB"))
    x = torch.from_numpy(imgs).permute(0, 3, 1, 2).float() / 255.0

    # geometry: in_norm = f * out_norm / s + t   (align_corners=False normalised coordinates)
    s = np.exp(rng.uniform(np.log(cfg.zoom[0]), np.log(cfg.zoom[1]), B))
    flip = (rng.random(B) < 0.5) if cfg.flip else np.zeros(B, bool)
    fx = np.where(flip, -1.0, 1.0)
    lim = np.abs(1 - 1 / s) + 0.1
    tx = rng.uniform(-lim, lim)
    ty = rng.uniform(-lim, lim)
    theta = np.zeros((B, 2, 3), np.float32)
    theta[:, 0, 0] = fx / s
    theta[:, 1, 1] = 1 / s
    theta[:, 0, 2] = tx
    theta[:, 1, 2] = ty
    grid = F.affine_grid(torch.from_numpy(theta), (B, 3, h, w), align_corners=False)
    x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    pts = warp_points(points, fx, s, tx, ty, w, h, flip, perm)

    # photometric
    def u(lo, hi, shape=(B, 1, 1, 1)):
        return torch.from_numpy(rng.uniform(lo, hi, shape).astype(np.float32))

    grey = x.mean(1, keepdim=True)
    x = grey + (x - grey) * u(0.4, 1.6)  # saturation
    x = x * u(0.85, 1.15, (B, 3, 1, 1))  # white balance
    mean = x.mean((1, 2, 3), keepdim=True)
    x = mean + (x - mean) * u(0.6, 1.4)  # contrast
    x = x * u(0.6, 1.4)  # brightness
    x = x.clamp(0, 1) ** u(0.7, 1.4)  # gamma
    g = torch.from_numpy(rng.random(B) < cfg.grey_p)
    if g.any():
        x[g] = x[g].mean(1, keepdim=True).expand(-1, 3, -1, -1)
    bl = torch.from_numpy(rng.random(B) < cfg.blur_p)
    if bl.any():
        sig = float(rng.uniform(0.5, 1.2))
        k = torch.exp(-0.5 * (torch.arange(-2, 3, dtype=torch.float32) / sig) ** 2)
        k = k / k.sum()
        xb = x[bl]
        xb = F.conv2d(
            F.pad(xb, (2, 2, 0, 0), mode="replicate"),
            k.view(1, 1, 1, 5).repeat(3, 1, 1, 1),
            groups=3,
        )
        xb = F.conv2d(
            F.pad(xb, (0, 0, 2, 2), mode="replicate"),
            k.view(1, 1, 5, 1).repeat(3, 1, 1, 1),
            groups=3,
        )
        x[bl] = xb
    noise = torch.from_numpy(rng.standard_normal(x.shape).astype(np.float32))
    x = (x + noise * u(0.0, cfg.noise_max)).clamp(0, 1)
    return x, torch.from_numpy(pts.astype(np.float32))


# ------------------------------------------------------------------ threads
def pick_threads(
    step: Callable[[], None], candidates: Sequence[int] = (1, 2), reps: int = 3
) -> tuple[int, dict]:
    """Time ``step`` under each thread count; returns the fastest and the timings (s/step)."""
    times = {}
    for n in candidates:
        if n > (os.cpu_count() or 1):
            continue
        torch.set_num_threads(n)
        step()  # warm-up
        t0 = time.perf_counter()
        for _ in range(reps):
            step()
        times[n] = (time.perf_counter() - t0) / reps
    best = min(times, key=times.get)
    torch.set_num_threads(best)
    return best, times


# ------------------------------------------------------------------ evaluation
@torch.no_grad()
def predict_peaks(
    model: KeypointNet,
    data: KeypointData,
    threshold: float,
    nms_radius: float,
    batch_size: int = 32,
) -> list[list[np.ndarray]]:
    """Peaks in ORIGINAL image coordinates for every image of ``data``."""
    model.eval()
    cfg = model.config
    out = []
    for s in range(0, len(data), batch_size):
        x = torch.from_numpy(data.images[s : s + batch_size]).permute(0, 3, 1, 2)
        maps = torch.sigmoid(model(KeypointNet.normalise(x))).numpy()
        for b in range(len(maps)):
            n = s + b
            W, H = (int(v) for v in data.image_sizes[n])
            r = float(data.ratio[n])
            scale, offset = stride_transform(cfg.stride, (W, H), (W * r, H * r))
            hm = Heatmaps(
                maps[b], cfg.channels, (W, H), cfg.stride, scale, offset, cfg.channel_classes
            )
            out.append(extract_peaks(hm, threshold, nms_radius * W / 320))
    return out


def evaluate_model(
    model: KeypointNet, data: KeypointData, thresholds=THRESHOLDS, nms_radius: float = 8.0
) -> dict:
    """Keypoint metrics of ``model`` on ``data`` at several thresholds (original pixels).

    The top level holds the metrics of the model's FIRST class (the headline, chairs by
    default); ``"classes"`` holds every class's own, each over that class's channels only.
    """
    pk = predict_peaks(model, data, min(thresholds), nms_radius)
    r = data.ratio[:, None, None, None]
    pts = (data.points + 0.5) / r - 0.5
    cfg = model.config
    per = {}
    for cls, _ in cfg.classes:
        sl = model.channel_slice(cls)
        per[cls] = keypoint_metrics(
            [p[sl] for p in pk],
            pts[:, :, sl],
            data.flags[:, :, sl],
            data.bins,
            data.image_sizes[:, 0],
            cfg.channels[sl],
            thresholds,
        )
        per[cls]["class"] = cls
    out = dict(per[cfg.classes[0][0]])
    out["classes"] = per
    return out


# ------------------------------------------------------------------ weights
def save_weights(path: str | Path, model: KeypointNet, state: dict | None, meta: dict) -> None:
    """Ship-ready weights (float16 state dict, config, meta) and ``<path>.json`` beside them."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    sd = state if state is not None else model.state_dict()
    sd = {k: (v.half() if v.is_floating_point() else v) for k, v in sd.items()}
    blob = {"config": model.config.to_dict(), "ema": sd, "meta": plain(meta)}
    with atomic_path(p) as tmp:
        torch.save(blob, tmp)
    write_text(p.with_suffix(".json"), json.dumps(plain(meta), indent=1, sort_keys=True) + "\n")


def plain(obj):
    """``obj`` with numpy scalars turned into Python numbers (a JSON round trip), so files made
    from it load with ``torch.load(weights_only=True)``."""
    return json.loads(json.dumps(obj, default=lambda v: v.item() if hasattr(v, "item") else str(v)))


def _dataset_seeds(folders: Sequence[str | Path]) -> list:
    seeds = []
    for f in folders:
        m = Path(f) / "manifest.json"
        if m.is_file():
            try:
                d = json.loads(m.read_text())
            except json.JSONDecodeError:
                continue
            seeds.append(
                {
                    k: d.get(k)
                    for k in (
                        "seed",
                        "split",
                        "generator_version",
                        "n",
                        "size",
                        "version",
                        "layouts",
                    )
                    if k in d
                }
            )
    return seeds


# ------------------------------------------------------------------ training
def restore_state(state: dict, model, ema, opt, rng: np.random.Generator) -> None:
    """Put a checkpoint's model, EMA, optimiser and both RNG states back (in place)."""
    model.load_state_dict(state["model"])
    ema.load_state_dict(state["ema"])
    opt.load_state_dict(state["opt"])
    rng.bit_generator.state = state["rng"]
    torch.set_rng_state(state["torch_rng"])


def resume_state(out: Path, checkpoint=None, fresh: bool = False) -> tuple[Path, dict | None]:
    """The checkpoint path of a training run (default ``OUT.ckpt``) and its state, or None when
    there is none or ``fresh`` asks to ignore it."""
    ckpt_path = Path(checkpoint) if checkpoint else Path(out).with_name(Path(out).name + ".ckpt")
    if not ckpt_path.is_file() or fresh:
        return ckpt_path, None
    return ckpt_path, load_checkpoint(ckpt_path)


def load_checkpoint(path: str | Path) -> dict:
    """A training checkpoint, read with ``weights_only=True`` (a crafted file cannot run code).

    Everything a checkpoint holds is tensors, numbers, strings and containers: the optimiser
    state, the numpy RNG state (a dict of ints) and the torch RNG state (a tensor); older
    checkpoints' numpy scalars are allowed. Raises ValueError naming the file otherwise.
    """
    state = safe_torch_load(path, "training checkpoint")
    missing = [k for k in ("model", "ema", "opt", "rng", "torch_rng") if not isinstance(state, dict)
               or k not in state]
    if missing:
        raise ValueError(f"{path}: not a training checkpoint (no {missing[0]!r})")
    return state


def _split_folders(data) -> tuple[list[Path], list[Path] | None]:
    items = [data] if isinstance(data, (str, Path)) else list(data)
    train_dirs: list[Path] = []
    val_dirs: list[Path] = []
    for item in items:
        d = Path(item)
        if (d / "annotations").is_dir():
            train_dirs.append(d)
        elif (d / "train" / "annotations").is_dir():
            train_dirs.append(d / "train")
            if (d / "val" / "annotations").is_dir():
                val_dirs.append(d / "val")
        else:
            raise ValueError(
                f"{d}: neither a dataset folder (images/, annotations/) nor a root "
                "with train/ (and val/) dataset folders"
            )
    return train_dirs, (val_dirs or None)


def train_val_data(data, val, model_config, cache_dir, config, progress: bool = True):
    """``(train, val, train_dirs, val_dirs)``: KeypointData of ``val`` (a folder) or the data's
    ``val`` folder, else of a seeded ``config.val_fraction`` of the training images (``val_dirs``
    then empty), and the folders they came from."""
    train_dirs, val_dirs = _split_folders(data)
    if val is not None:
        val_dirs = [Path(val)]
    full = load_keypoint_data(train_dirs, model_config, cache_dir, progress=progress)
    if val_dirs:
        vdata = load_keypoint_data(val_dirs, model_config, cache_dir, progress=progress)
        tdata = full
    else:
        order = np.random.default_rng(config.seed).permutation(len(full))
        nv = max(1, int(round(config.val_fraction * len(full))))
        vdata, tdata = full.subset(np.sort(order[:nv])), full.subset(np.sort(order[nv:]))
    if len(tdata) == 0:
        raise ValueError("no training images left after the validation split")
    return tdata, vdata, train_dirs, val_dirs


def train(
    data: str | Path | Sequence[str | Path],
    out: str | Path,
    config: TrainConfig,
    model_config: ModelConfig | None = None,
    checkpoint: str | Path | None = None,
    val: str | Path | None = None,
    cache_dir: str | Path | None = None,
    fresh: bool = False,
    init: str | Path | None = None,
    command: str | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict:
    """Train (or resume training) and write the best weights to ``out``.

    Parameters
    ----------
    data : dataset folder(s), or root(s) holding ``train/`` and ``val/`` dataset folders.
    out : path of the shipped-format weights (``.pt``), written whenever validation improves.
    config : TrainConfig (``epochs`` or ``minutes`` bounds THIS invocation).
    model_config : architecture (ignored when resuming: the checkpoint's is used).
    checkpoint : resumable state (default ``<out>.ckpt``); resumed from unless ``fresh``.
    val : validation dataset folder (default: ``data``'s ``val/``, else a held-out fraction).
    init : shipped-format weights to start from when there is no checkpoint to resume.

    Returns
    -------
    dict : the history and the best validation figures.
    """
    out = Path(out)
    ckpt_path, state = resume_state(out, checkpoint, fresh)
    if state is not None:
        model_config = ModelConfig.from_dict(state["model_config"])
    model_config = model_config or ModelConfig()

    tdata, vdata, train_dirs, val_dirs = train_val_data(data, val, model_config, cache_dir, config,
                                                        progress)

    torch.manual_seed(config.seed)
    model = KeypointNet(model_config)
    ema = KeypointNet(model_config)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    hist: list[dict] = []
    best = {"score": -1.0, "rule": SCORE_RULE}
    epoch = 0
    total_steps = 0
    seen = 0
    train_seconds = 0.0
    if state is not None:
        restore_state(state, model, ema, opt, rng)
        hist = state["history"]
        best = state["best"]
        if best.get("rule") != SCORE_RULE:  # scored another way: re-earn "best" under this rule
            best = {"score": -1.0}
        epoch = state["epoch"]
        total_steps = state["steps"]
        seen = state["seen"]
        train_seconds = state["train_seconds"]
        log(
            f"resuming from {ckpt_path}: epoch {epoch}, {total_steps} steps, "
            f"{train_seconds / 60:.1f} min trained"
        )
    else:
        if init is not None:  # start from shipped-format weights (fine-tuning, no checkpoint)
            blob = safe_torch_load(init, "keypoint weights file")
            if ModelConfig.from_dict(blob["config"]) != model_config:
                raise ValueError(f"--init {init}: its architecture differs from the one asked for")
            model.load_state_dict(
                {k: v.float() if v.is_floating_point() else v for k, v in blob["ema"].items()}
            )
            log(f"initialised from {init}")
        ema.load_state_dict(model.state_dict())
    for p in ema.parameters():
        p.requires_grad_(False)
    # channels-last convolutions measured 1.1-1.4x faster on this CPU
    model.to(memory_format=torch.channels_last)
    ema.to(memory_format=torch.channels_last)

    cfg = model_config
    iw, ih = cfg.input_size
    map_shape = (ih // 4 + (ih % 4 > 0), iw // 4 + (iw % 4 > 0))
    perm = flip_permutation(cfg.channels, cfg.channel_classes)
    bs = min(config.batch_size, len(tdata))
    steps_per_epoch = max(1, len(tdata) // bs)
    log(
        f"model: {count_parameters(model) / 1e6:.2f} M parameters, {cfg.num_channels} channels "
        f"{cfg.channels}; train {len(tdata)} images, val {len(vdata)}"
    )

    def batch_step(idx: np.ndarray, lr: float) -> float:
        model.train()
        x, pts = _augment(tdata.images[idx], tdata.points[idx], config, rng, perm)
        tgt = make_targets(pts, map_shape, config.sigma)
        logits = model(((x - 0.45) / 0.25).contiguous(memory_format=torch.channels_last))
        loss = quality_focal_loss(logits, tgt)
        optimizer_step(model, ema, opt, loss, lr, config.ema, total_steps)
        return loss.item()

    # threads: measured on real steps with the model at its current weights (then restored)
    if config.threads is None:
        snap = (
            {k: v.clone() for k, v in model.state_dict().items()},
            opt.state_dict(),
            {k: v.clone() for k, v in ema.state_dict().items()},
            rng.bit_generator.state,
        )
        probe = np.arange(bs)
        threads, timing = pick_threads(lambda: batch_step(probe, 0.0))
        model.load_state_dict(snap[0])
        opt.load_state_dict(snap[1])
        ema.load_state_dict(snap[2])
        rng.bit_generator.state = snap[3]
        log(
            f"threads: {threads} (s/step: "
            + ", ".join(f"{k}: {v:.3f}" for k, v in timing.items())
            + ")"
        )
    else:
        threads = int(config.threads)
        torch.set_num_threads(threads)

    budget_s = config.minutes * 60 if config.minutes else None
    max_epochs = config.epochs if config.epochs else (None if budget_s else 1)
    start_epoch = epoch
    start_seconds = train_seconds
    t_start = time.perf_counter()
    stop = {"flag": False}

    def on_signal(signum, frame):  # finish the step, checkpoint, exit cleanly
        stop["flag"] = True

    old = signal.signal(signal.SIGTERM, on_signal)
    est_total = (max_epochs * steps_per_epoch) if max_epochs else None

    def lr_at(progress: float) -> float:
        warm = (
            min(1.0, (total_steps + 1) / max(1, config.warmup_steps)) if start_epoch == 0 else 1.0
        )
        return config.lr * warm * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, progress))))

    def save_ckpt():
        # plain numbers only: the file must load with weights_only=True
        with atomic_path(ckpt_path) as tmp:
            torch.save(
                {
                    "model": model.state_dict(),
                    "ema": ema.state_dict(),
                    "opt": opt.state_dict(),
                    "rng": plain(rng.bit_generator.state),
                    "torch_rng": torch.get_rng_state(),
                    "history": plain(hist),
                    "best": plain(best),
                    "epoch": epoch,
                    "steps": total_steps,
                    "seen": seen,
                    "train_seconds": train_seconds,
                    "model_config": cfg.to_dict(),
                    "train_config": plain(asdict(config)),
                },
                tmp,
            )

    last_ckpt = [time.perf_counter()]
    try:
        while True:
            if max_epochs is not None and epoch - start_epoch >= max_epochs:
                break
            order = rng.permutation(len(tdata))
            bar = tqdm(
                range(steps_per_epoch),
                desc=f"epoch {epoch + 1}",
                disable=not progress,
                file=sys.stderr,
                dynamic_ncols=False,
                ncols=110,
                mininterval=5.0,
            )
            losses = []
            te = time.perf_counter()
            for i in bar:
                elapsed = time.perf_counter() - t_start
                if budget_s is not None:
                    prog = elapsed / budget_s
                else:
                    prog = ((epoch - start_epoch) * steps_per_epoch + i) / max(1, est_total)
                if (budget_s is not None and elapsed >= budget_s) or stop["flag"]:
                    break
                idx = np.sort(order[i * bs : (i + 1) * bs])
                loss = batch_step(idx, lr_at(prog))
                losses.append(loss)
                total_steps += 1
                seen += len(idx)
                if time.perf_counter() - last_ckpt[0] > 300:  # mid-epoch safety checkpoint
                    train_seconds = start_seconds + (time.perf_counter() - t_start)
                    save_ckpt()
                    last_ckpt[0] = time.perf_counter()
                if i % 5 == 0:
                    rate = (i + 1) * bs / (time.perf_counter() - te)
                    bar.set_postfix_str(f"loss {np.mean(losses[-50:]):.3f} {rate:.1f} img/s")
                    if not progress and i % 50 == 0:  # a line now and then for log files
                        log(
                            f"  step {total_steps}: loss {np.mean(losses[-50:]):.3f}, "
                            f"{rate:.1f} img/s, lr {lr_at(prog):.2e}"
                        )
            bar.close()
            train_seconds = start_seconds + (time.perf_counter() - t_start)
            if not losses:
                break
            full_epoch = len(losses) == steps_per_epoch
            epoch += 1 if full_epoch else 0
            tv = time.perf_counter()
            m = evaluate_model(ema, vdata, THRESHOLDS, config.nms_radius)
            thr = choose_threshold(m, config.min_precision)
            row = m["by_threshold"][f"{thr:.2f}"]
            score = f1_score(row)
            rec = {
                "epoch": epoch,
                "partial": not full_epoch,
                "steps": total_steps,
                "seen": seen,
                "train_minutes": round(train_seconds / 60, 2),
                "loss": float(np.mean(losses)),
                "threshold": thr,
                "recall_visible": row["recall_visible"],
                "recall_occluded": row["recall_occluded"],
                "precision": row["precision"],
                "score": score,
                "threads": threads,
                "img_per_s": round(len(losses) * bs / max(1e-9, tv - te), 2),
            }
            hist.append(rec)
            log(
                f"epoch {epoch}{' (partial)' if not full_epoch else ''}: loss {rec['loss']:.4f}, "
                f"{rec['img_per_s']} img/s, "
                f"val @ {thr:.2f}: {format_metrics(row)} [{time.perf_counter() - tv:.0f} s]"
            )
            if score > best["score"]:
                best = {
                    "rule": SCORE_RULE,
                    "score": score,
                    "epoch": epoch,
                    "steps": total_steps,
                    "threshold": thr,
                    "metrics": m,
                }
                meta = {
                    "command": command,
                    "data": [str(d) for d in train_dirs],
                    "val_data": [str(d) for d in val_dirs] if val_dirs else "held-out fraction",
                    "data_seeds": _dataset_seeds(train_dirs + (val_dirs or [])),
                    "train_seed": config.seed,
                    "threshold": thr,
                    "nms_radius": config.nms_radius,
                    "sigma": config.sigma,
                    "sigma_image_px": config.sigma
                    * cfg.stride
                    / min(float(r) for r in vdata.ratio[:1]),
                    "epoch": epoch,
                    "steps": total_steps,
                    "images_seen": seen,
                    "train_minutes": round(train_seconds / 60, 2),
                    "threads": threads,
                    "n_train": len(tdata),
                    "n_val": len(vdata),
                    "validation": {
                        "tol_frac": m["tol_frac"],
                        "threshold": thr,
                        **{k: v for k, v in row.items()},
                    },
                    "validation_by_threshold": {
                        t: {
                            k: r[k]
                            for k in ("recall_visible", "recall_occluded", "precision", "n_peaks")
                        }
                        for t, r in m["by_threshold"].items()
                    },
                    "validation_by_class": {
                        c: {
                            k: v
                            for k, v in cm["by_threshold"][f"{thr:.2f}"].items()
                            if k not in ("by_keypoint",)
                        }
                        for c, cm in m["classes"].items()
                    },
                    "train_config": {k: v for k, v in asdict(config).items() if k != "extra"},
                }
                save_weights(out, ema, ema.state_dict(), meta)
                log(f"  new best -> {out}")
            save_ckpt()
            if stop["flag"] or (budget_s is not None and time.perf_counter() - t_start >= budget_s):
                break
    finally:
        signal.signal(signal.SIGTERM, old)
    return {
        "history": hist,
        "best": {k: v for k, v in best.items() if k != "metrics"},
        "checkpoint": str(ckpt_path),
        "out": str(out),
    }


def optimizer_step(model, ema, opt, loss, lr: float, ema_decay: float, step: int) -> None:
    """One optimiser step at learning rate ``lr`` (gradients clipped at norm 5), then the EMA.

    The EMA decay warms up (as timm's) so that early steps are not dominated by the init.
    Shared by every network trained in the package.
    """
    for g in opt.param_groups:
        g["lr"] = lr
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
    opt.step()
    with torch.no_grad():
        dec = min(ema_decay, (1 + step) / (10 + step))
        for pe, pm in zip(ema.parameters(), model.parameters(), strict=True):
            pe.mul_(dec).add_(pm.detach(), alpha=1 - dec)
        for be, bm in zip(ema.buffers(), model.buffers(), strict=True):
            be.copy_(bm)
