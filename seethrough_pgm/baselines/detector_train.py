"""Training of the detector baseline (``seethrough train-detector``) and its 2D validation.

Training reuses the keypoint training's augmentation (zoom, shift, flip, colour, blur, noise,
JPEG; a flip negates ``alpha``), its quality focal loss (on the centre heatmap) and its EMA /
AdamW / warm-up + cosine recipe. Every name here is also importable from
:mod:`seethrough_pgm.baselines.detector`.
"""

from __future__ import annotations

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
from tqdm import tqdm

from seethrough_pgm.atomic import atomic_path, write_text
from seethrough_pgm.baselines.centernet import (
    CenterNet,
    DetectionData,
    DetectorConfig,
    _normalise,
    decode,
    detection_loss,
    detection_targets,
    load_detection_data,
)
from seethrough_pgm.baselines.lift import box_iou2d
from seethrough_pgm.keypoints.train import (
    TrainConfig,
    _augment,
    _split_folders,
    optimizer_step,
    restore_state,
    resume_state,
)
from seethrough_pgm.keypoints.train import _dataset_seeds as kp_seeds

__all__ = ["DetectorTrainConfig", "evaluate_2d", "save_weights", "train_detector"]


# ------------------------------------------------------------------ evaluation (2D)
def _match_2d(dets, gt_boxes, gt_alpha, gt_bins, iou: float = 0.5, tau_deg: float = 30.0):
    """Per-threshold counts of (box IoU >= iou and angle < tau) matches, greedy by score."""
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
