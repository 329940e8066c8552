"""Evidence fusion (issue 18, item 5): the box detector's support as a unary factor.

Two subcommands:

``fit --data VAL --out fusion.json``
    On a synthetic VAL split (never the test split, never photos): the shipped keypoint
    network's candidates of every image (``SeeThrough.propose``), each with its round-1 unary
    ratio ``x`` and the detector's support ``e`` (:func:`seethrough_pgm.inference.evidence.box_support`
    of its projected 3D box). A candidate is positive when it lies within tau_J = 0.25 m and
    30 deg of a ground-truth chair (LocAng's criterion). Two logistic regressions
    (scikit-learn): ``logit x`` alone -> ``(a0, c0)``, and ``(logit x, logit e)`` -> ``(a1, b1, c1)``.
    The weights keep the keypoint term at ``w_unary``: ``weight = w_unary b1 / a1``,
    ``shift = -w_unary (c1 / a1 - c0 / a0)`` (the tuned ``unary_bias`` keeps its meaning).
    Also reports each source alone and fused as a ranking (ROC AUC, average precision).

``eval --data VAL --grid W:E0,... --out grid.json`` then ``pick --grid-result grid.json --out fusion.json``
    The shipped weights: end-to-end LocAng F1 on val renders for each ``(weight, neutral
    support e0)`` (energy ``weight * (-logit e + logit e0)``), the best kept. The regression's
    weights (``fit``) gate too hard end to end: they lower recall on val (see the README there).

``eval --data DIR [--limit N] --fusion fusion.json``
    The default selection with the keypoint unaries only against the same with the detector's
    evidence added, on the same candidates (``SeeThrough.propose`` once per image): LocAng
    P / R / F1 over all chairs and per occlusion bin, and the paired bootstrap interval of the
    F1 difference (2000 resamples over images).

    python benchmarks/evidence_fusion.py fit --data /work/scratch/h18/val --out seethrough_pgm/data/baselines/fusion.json
    python benchmarks/evidence_fusion.py eval --data /work/scratch/data/test --limit 60 \\
        --out benchmarks/results/evidence_fusion/test60.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from occlusion_aware import BINS, _f1, _rows, chair_truth  # the same truth, counting and statistic


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _features(st, det_ev, item, kp):
    """(logit x, e, label) of every candidate of one image, and the annotation."""
    from seethrough_pgm.inference.graph import clip_unit, unary_ratios
    from seethrough_pgm.keypoints.detector import load_image
    from seethrough_pgm.world.schema import load_annotation

    ann = load_annotation(item.annotation)
    img = load_image(item.image)
    cam = ann.camera
    hm = kp.heatmaps(img)
    stage = st.propose(hm, cam)
    c = stage["candidates"]["chair"]
    if not len(c):
        return np.zeros(0), np.zeros(0), np.zeros(0, bool)
    h = stage["heatmaps"]["chair"]
    x = unary_ratios(cam.project(c.keypoints_3d), h, st._sigma(h))
    x, _ = clip_unit(x, st.config.eps_unary)
    e = det_ev(img, cam)["chair"].support(c, cam)
    poses = np.array([o.pose.as_array()[:3] for o in ann.scene.objects if o.cls == "chair"]).reshape(-1, 3)
    if len(poses):
        d = np.hypot(c.x[:, None] - poses[None, :, 0], c.z[:, None] - poses[None, :, 1])
        a = np.abs(_wrap(c.theta[:, None] - poses[None, :, 2]))
        y = ((d < 0.25) & (a < math.radians(30))).any(1)
    else:
        y = np.zeros(len(c), bool)
    return np.log(x) - np.log1p(-x), e, y


def fit(args) -> int:
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import average_precision_score, roc_auc_score

    from seethrough_pgm.baselines.detector import CenterNetDetector
    from seethrough_pgm.baselines.evidence import DetectorEvidence
    from seethrough_pgm.evaluation.study import load_items
    from seethrough_pgm.inference.evidence import FusionWeights
    from seethrough_pgm.keypoints import KeypointDetector
    from seethrough_pgm.pipeline import SeeThrough

    kp = KeypointDetector.load_default()
    st = SeeThrough(["chair"], detector=kp)
    floor = args.floor
    dev = DetectorEvidence(CenterNetDetector.load_default(), FusionWeights(0.0, 0.0, floor))
    items = load_items(args.data, args.limit)
    LX, E, Y = [], [], []
    for n, item in enumerate(items, 1):
        lx, e, y = _features(st, dev, item, kp)
        LX.append(lx)
        E.append(e)
        Y.append(y)
        print(f"{n}/{len(items)} {item.stem}: {len(y)} candidates, {int(y.sum())} positive",
              file=sys.stderr, flush=True)
    lx, e, y = np.concatenate(LX), np.concatenate(E), np.concatenate(Y)
    ec = np.clip(e, floor, 1 - floor)
    le = np.log(ec) - np.log1p(-ec)
    lr0 = LogisticRegression(C=1e4, max_iter=1000).fit(lx[:, None], y)
    lr1 = LogisticRegression(C=1e4, max_iter=1000).fit(np.stack([lx, le], 1), y)
    a0, c0 = float(lr0.coef_[0, 0]), float(lr0.intercept_[0])
    a1, b1, c1 = float(lr1.coef_[0, 0]), float(lr1.coef_[0, 1]), float(lr1.intercept_[0])
    w_unary = st.config.w_unary
    weight = max(0.0, w_unary * b1 / a1)
    shift = -w_unary * (c1 / a1 - c0 / a0)
    rank = {"keypoints": lx, "detector": le, "fused": a1 * lx + b1 * le}
    quality = {k: {"roc_auc": round(float(roc_auc_score(y, v)), 4),
                   "average_precision": round(float(average_precision_score(y, v)), 4)}
               for k, v in rank.items()}
    cmd = "python benchmarks/evidence_fusion.py " + " ".join(sys.argv[1:])
    w = FusionWeights(round(weight, 6), round(shift, 6), floor,
                      fitted_on=f"{args.data} ({len(items)} synthetic val images); {cmd}")
    if args.out:
        w.save(args.out)
    report = {"command": cmd, "images": len(items), "candidates": int(len(y)), "positives": int(y.sum()),
              "keypoints_only": {"a": a0, "c": c0}, "fused": {"a": a1, "b": b1, "c": c1},
              "w_unary": w_unary, "weights": w.to_dict(), "ranking": quality}
    print(json.dumps(report, indent=1))
    if args.report:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(json.dumps(report, indent=1) + "\n")
    return 0


def evaluate(args) -> int:
    from seethrough_pgm.baselines.evidence import DetectorEvidence
    from seethrough_pgm.evaluation import Accumulator
    from seethrough_pgm.evaluation.study import load_items
    from seethrough_pgm.inference.evidence import BoxEvidence, FusionWeights
    from seethrough_pgm.keypoints import KeypointDetector
    from seethrough_pgm.keypoints.detector import load_image
    from seethrough_pgm.pipeline import SeeThrough
    from seethrough_pgm.synth.occlusion import occlusion_bins, occlusion_of_boxes
    from seethrough_pgm.world.schema import load_annotation
    from seethrough_pgm.world.visualize import box_corners_3d

    kp = KeypointDetector.load_default()
    st = SeeThrough(["chair"], detector=kp)
    dev = DetectorEvidence.load_default(fusion=args.fusion)
    scales = [float(v) for v in args.scales.split(",") if v.strip()]
    w = dev.weights
    variants = {("fused" if k == 1.0 else f"fused x{k:g}"): FusionWeights(w.weight * k, w.shift * k, w.floor)
                for k in scales}
    for g in args.grid.split(",") if args.grid else []:
        # weight:e0 -> energy weight * (-logit e + logit e0): neutral at support e0
        wt, e0 = (float(v) for v in g.split(":"))
        variants[f"w={wt:g} e0={e0:g}"] = FusionWeights(wt, wt * float(np.log(e0 / (1 - e0))), w.floor)
    names = ("keypoints", *variants)
    accs = {k: Accumulator() for k in names}
    per_image = {k: [] for k in names}
    items = load_items(args.data, args.limit)
    t0 = time.perf_counter()
    for n, item in enumerate(items, 1):
        ann = load_annotation(item.annotation)
        cam = ann.camera
        img = load_image(item.image)
        stage = st.propose(kp.heatmaps(img), cam)
        ev = dev(img, cam)["chair"]
        stages = {"keypoints": stage, **{k: {**stage, "evidence": {"chair": BoxEvidence(ev.boxes, ev.scores, v)}}
                                         for k, v in variants.items()}}
        gt, gt_bins, corners = chair_truth(ann)
        for k in names:
            m = st.select(stages[k], cam)
            res = m.scene_objects()
            pb = occlusion_bins(occlusion_of_boxes(cam, box_corners_3d(res.boxes), corners)) if len(res) else []
            one = Accumulator()
            one.add(res, gt, truth_bins=gt_bins, result_bins=pb)
            accs[k].add(res, gt, truth_bins=gt_bins, result_bins=pb)
            per_image[k].append([_rows(one, b) for b in BINS])
        print(f"{n}/{len(items)} {item.stem} {time.perf_counter() - t0:.0f}s", file=sys.stderr, flush=True)
    arr = {k: np.asarray(v, float) for k, v in per_image.items()}
    boot = np.random.default_rng(0).integers(0, len(items), size=(2000, len(items)))
    cmd = "python benchmarks/evidence_fusion.py " + " ".join(sys.argv[1:])
    out = {"command": cmd, "data": str(args.data), "images": len(items), "results": {},
           "variants": {k: v.to_dict() for k, v in variants.items()}}
    lines = [f"# Evidence fusion: {len(items)} images of `{args.data}` (evaluate's order, seed 0), "
             "shipped keypoint maps, same candidates for both", "", f"`{cmd}`", "",
             "| unaries | bin | GT | results | LocAng P | LocAng R | LocAng F1 | dF1 vs keypoints (95% paired bootstrap) |",
             "|---|---|---|---|---|---|---|---|"]
    for k in names:
        out["results"][k] = {}
        for bi, b in enumerate(BINS):
            la = accs[k].summary(b)["locang"]
            d = _f1(arr[k][:, bi].sum(0)) - _f1(arr["keypoints"][:, bi].sum(0))
            db = _f1(arr[k][boot, bi].sum(1)) - _f1(arr["keypoints"][boot, bi].sum(1))
            lo, hi = np.percentile(db, [2.5, 97.5])
            c = arr[k][:, bi].sum(0)
            out["results"][k][b or "all"] = {"precision": la["precision"], "recall": la["recall"], "f1": la["f1"],
                                            "gt": int(c[3]), "results": int(c[1]),
                                            "df1": float(d), "df1_ci": [float(lo), float(hi)]}
            lines.append(f"| {k} | {b or 'all'} | {int(c[3])} | {int(c[1])} | {la['precision']:.3f} | "
                         f"{la['recall']:.3f} | {la['f1']:.3f} | {d:+.3f} ({lo:+.3f}..{hi:+.3f}) |")
    print("\n".join(lines))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1) + "\n")
        args.out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return 0


def pick(args) -> int:
    """The val grid's best variant (LocAng F1 over all chairs) as the fusion weights file."""
    from seethrough_pgm.inference.evidence import FusionWeights

    d = json.loads(Path(args.grid_result).read_text())
    cands = {k: v for k, v in d["variants"].items()}
    best = max(cands, key=lambda k: d["results"][k]["all"]["f1"])
    r = d["results"][best]["all"]
    w = FusionWeights(float(cands[best]["weight"]), float(cands[best]["shift"]), float(cands[best]["floor"]),
                      fitted_on=f"best LocAng F1 ({r['f1']:.3f}, keypoints alone "
                                f"{d['results']['keypoints']['all']['f1']:.3f}) of the variants of "
                                f"`{d['command']}` ({d['images']} synthetic val images); "
                                f"python benchmarks/evidence_fusion.py pick --grid-result {args.grid_result}")
    print(best, json.dumps(w.to_dict()))
    if args.out:
        w.save(args.out)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fit")
    f.add_argument("--data", type=Path, required=True)
    f.add_argument("--limit", type=int)
    f.add_argument("--floor", type=float, default=0.02)
    f.add_argument("--out", type=Path)
    f.add_argument("--report", type=Path)
    e = sub.add_parser("eval")
    e.add_argument("--data", type=Path, required=True)
    e.add_argument("--limit", type=int)
    e.add_argument("--fusion", type=Path)
    e.add_argument("--scales", default="1", help="comma-separated multipliers of the fusion weight and shift")
    e.add_argument("--grid", help="more variants WEIGHT:E0,... (neutral at support E0), for tuning on val")
    e.add_argument("--out", type=Path)
    k = sub.add_parser("pick")
    k.add_argument("--grid-result", type=Path, required=True, help="an eval --grid run's JSON (on val)")
    k.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "pick":
        return pick(args)
    import torch

    torch.set_num_threads(1)
    return fit(args) if args.cmd == "fit" else evaluate(args)


if __name__ == "__main__":
    raise SystemExit(main())
