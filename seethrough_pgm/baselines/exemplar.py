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
import math
import shlex
import sys
import time
import zlib
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

# The bank (features, views, negatives, classifiers) and the detector live beside this
# module, which builds and calibrates banks; their names, private ones included, stay
# importable from here.
from seethrough_pgm.baselines.exemplar_bank import (  # noqa: F401
    _MARGIN,
    _SCORE_SLOPE,
    CELL,
    CHAIR_HEIGHT,
    DEFAULT_BANK,
    DEFAULT_VIEWS,
    MAX_CANDIDATES,
    TEMPLATE_BLOCKS,
    ExemplarBank,
    _subset,
    _template,
    hog_blocks,
    negative_images,
    negative_statistics,
    pool_views,
    render_view,
)
from seethrough_pgm.baselines.exemplar_detector import (  # noqa: F401
    ExemplarDetector,
    _window_boxes,
    floor_consistent,
)
from seethrough_pgm.baselines.lift import box_iou2d
from seethrough_pgm.evaluation.measures import ObjectTable, object_rows, symmetry_order
from seethrough_pgm.evaluation.metrics import SceneObjects
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.synth.dataset import SynthDataset
from seethrough_pgm.synth.occlusion import box_corners, occlusion_bins, occlusion_of_boxes
from seethrough_pgm.world.schema import Scene
from seethrough_pgm.world.visualize import box_corners_3d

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
    if look not in ("plain", "random", "train"):
        raise ValueError(f"look must be 'plain', 'random' or 'train', got {look!r}")
    if object_class is None:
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




def negative_calibration(bank: ExemplarBank, images: Sequence[np.ndarray], fp_rate: float = 1e-4,
                         progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Per exemplar: mean z over all negative windows and the z exceeded at ``fp_rate``."""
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




def calibrate_threshold(detector: ExemplarDetector, folder: str | Path, n: int = 60,
                        iou: float = 0.5, candidates: Sequence[float] | None = None) -> dict:
    """The threshold with the best 2D F1 on the first ``n`` images of a dataset folder (use val).

    Positives are the low-occlusion chairs whose amodal box lies inside the image, or, where
    the detector's windows reach past the border (``detector.pad``), at least ``1 - pad`` of
    it in each direction (what a window can match); a detection with IoU >= ``iou`` on one of
    them is right, on any other chair it is ignored, elsewhere it is wrong.
    """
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
    return "python -m seethrough_pgm.baselines.exemplar " + shlex.join(argv if argv is not None else sys.argv[1:])


def _calibrate(detector: ExemplarDetector, folder: str, n: int, objective: str) -> dict:
    if objective == "locang":
        return calibrate_threshold_locang(detector, folder, n)
    return calibrate_threshold(detector, folder, n)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
