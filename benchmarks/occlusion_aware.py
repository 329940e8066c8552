"""Occlusion-aware evidence (issue 20, item 3): the default selection against the same with
``occlusion_aware`` on, on the same candidates.

Candidates are generated once per image (``SeeThrough.propose``) and every configuration selects
among them (``SeeThrough.select``), so the table isolates stage (iii). Images: a ``seethrough
synth`` split in ``seethrough evaluate``'s order (``--limit N``: its random sample, order seed 0);
maps from the SIMULATED detector (``SimulatedDetector(seed=1)``, as ``evaluate --detector
simulated``) or the shipped CNN. Measures: LocAng precision / recall / F1 over all chairs and per
occlusion bin (``synth.occlusion``), MaxIoU correspondence, tau_J = 0.25, tau_theta = 30 deg;
the difference in LocAng F1 of each configuration against the first, with a paired bootstrap
interval over images (2000 resamples).

Example::

    python benchmarks/occlusion_aware.py --data /work/scratch/data/test --limit 100 \\
        --out benchmarks/results/occlusion_aware/simulated_test100.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

CONFIGS = {
    "default": {},
    "occlusion_aware": {"occlusion_aware": True},
    "occlusion_aware+pairs": {"occlusion_aware": True, "occlusion_pairs": True},
    "no_pairwise": {"pairwise": False},
    "no_pairwise+occlusion_aware": {"pairwise": False, "occlusion_aware": True},
}
BINS = (None, "low", "medium", "heavy")


def _rows(acc, b):
    """(correct results, results, found truths, truths) of LocAng in bin b (None: all)."""
    P = [r for r in acc._rows["pred"] if b is None or r[1] == b]
    G = [r for r in acc._rows["gt"] if b is None or r[1] == b]
    return [sum(bool(r[5]) for r in P), len(P), sum(bool(r[5]) for r in G), len(G)]


def _f1(c: np.ndarray) -> np.ndarray:
    """LocAng F1 from pooled counts [..., 4]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        p = c[..., 0] / c[..., 1]
        r = c[..., 2] / c[..., 3]
        f = 2 * p * r / (p + r)
    return np.nan_to_num(f)


def keypoint_maps(kind: str):
    """``maps(ann, item) -> Heatmaps``: the SIMULATED detector's (``SimulatedDetector(seed=1)``,
    as ``evaluate --detector simulated``) or the shipped CNN's on the image."""
    if kind == "simulated":
        from seethrough_pgm.keypoints import SimulatedDetector

        det = SimulatedDetector(seed=1)
        return det, lambda ann, item: det.heatmaps(ann)
    from seethrough_pgm.keypoints import KeypointDetector
    from seethrough_pgm.keypoints.detector import load_image

    det = KeypointDetector.load_default()
    return det, lambda ann, item: det.heatmaps(load_image(item.image))


def chair_truth(ann):
    """The annotation's chairs as ``SceneObjects`` (those with an occlusion value), their
    occlusion bins and every object's box corners (for the results' bins)."""
    from seethrough_pgm.evaluation import SceneObjects
    from seethrough_pgm.synth.occlusion import box_corners, occlusion_bins

    scene = ann.scene
    occ = np.full(len(scene.objects), np.nan)
    for o in ann.objects:
        occ[o.index] = o.occlusion
    keep = [j for j, o in enumerate(scene.objects) if o.cls == "chair" and np.isfinite(occ[j])]
    gt = SceneObjects.from_scene(type(scene)(tuple(scene.objects[j] for j in keep)))
    return gt, occlusion_bins(occ[keep]), box_corners(scene.objects)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--limit", type=int)
    ap.add_argument("--detector", choices=("simulated", "shipped"), default="simulated")
    ap.add_argument("--config", type=Path, help="base InferenceConfig JSON (default: the shipped one)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME:KEY=VALUE",
                    help="add a configuration NAME (base + KEY=VALUE, JSON value; repeatable)")
    ap.add_argument("--only", help="comma-separated configuration names to run (default: all)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from seethrough_pgm.evaluation import Accumulator
    from seethrough_pgm.evaluation.study import load_items
    from seethrough_pgm.inference.config import InferenceConfig
    from seethrough_pgm.pipeline import SeeThrough
    from seethrough_pgm.synth.occlusion import occlusion_bins, occlusion_of_boxes
    from seethrough_pgm.world.schema import load_annotation
    from seethrough_pgm.world.visualize import box_corners_3d

    base = InferenceConfig.load(args.config) if args.config else InferenceConfig.load_default()
    configs = dict(CONFIGS)
    for s in args.set:
        name, kv = s.split(":", 1)
        k, v = kv.split("=", 1)
        configs.setdefault(name, {})[k] = json.loads(v)
    if args.only:
        configs = {k: configs[k] for k in args.only.split(",")}
    det, maps = keypoint_maps(args.detector)
    st = SeeThrough(["chair"], detector=det, config=base)
    cfgs = {k: base.replace(**v) for k, v in configs.items()}
    accs = {k: Accumulator() for k in configs}
    per_image = {k: [] for k in configs}  # [images, bins, 4]
    times = {k: [] for k in configs}
    items = load_items(args.data, args.limit)
    t_start = time.perf_counter()
    for n, item in enumerate(items, 1):
        ann = load_annotation(item.annotation)
        cam = ann.camera
        stage = st.propose(maps(ann, item), cam)
        gt, gt_bins, all_corners = chair_truth(ann)
        for name, cfg in cfgs.items():
            t0 = time.perf_counter()
            m = st.select(stage, cam, config=cfg)
            times[name].append(time.perf_counter() - t0)
            res = m.scene_objects()
            pb = occlusion_bins(occlusion_of_boxes(cam, box_corners_3d(res.boxes), all_corners)) \
                if len(res) else []
            one = Accumulator()
            one.add(res, gt, truth_bins=gt_bins, result_bins=pb)
            accs[name].add(res, gt, truth_bins=gt_bins, result_bins=pb)
            per_image[name].append([_rows(one, b) for b in BINS])
        print(f"{n}/{len(items)} {item.stem} {time.perf_counter() - t_start:.0f}s", file=sys.stderr, flush=True)

    rng = np.random.default_rng(0)
    arr = {k: np.asarray(v, float) for k, v in per_image.items()}  # [images, 4 bins, 4]
    n_img = len(items)
    boot = rng.integers(0, n_img, size=(2000, n_img))
    ref = next(iter(configs))
    cmd = "python benchmarks/occlusion_aware.py " + " ".join(argv if argv is not None else sys.argv[1:])
    out = {"command": cmd, "data": str(args.data), "images": n_img, "detector": args.detector,
           "base_config": base.to_dict(), "configs": configs, "results": {}}
    lines = [f"# {n_img} images of `{args.data}` (evaluate's order, seed 0); {args.detector} maps; "
             "same candidates for every configuration", "", f"`{cmd}`", "",
             "| config | bin | GT | results | LocAng P | LocAng R | LocAng F1 | dF1 vs "
             f"{ref} (95% paired bootstrap) | select s/img |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in configs:
        out["results"][name] = {"select_s_per_image": float(np.mean(times[name]))}
        for bi, b in enumerate(BINS):
            s = accs[name].summary(b)
            la = s["locang"]
            d = _f1(arr[name][:, bi].sum(0)) - _f1(arr[ref][:, bi].sum(0))
            db = _f1(arr[name][boot, bi].sum(1)) - _f1(arr[ref][boot, bi].sum(1))
            lo, hi = np.percentile(db, [2.5, 97.5])
            out["results"][name][b or "all"] = {
                "n_truth": s["n_truth"], "n_result": s["n_result"], "locang": la,
                "d_f1": float(d), "d_f1_ci95": [float(lo), float(hi)]}
            lines.append(f"| {name} | {b or 'all'} | {s['n_truth']} | {s['n_result']} | "
                         f"{la['precision']:.3f} | {la['recall']:.3f} | {la['f1']:.3f} | "
                         f"{d:+.3f} ({lo:+.3f}, {hi:+.3f}) | {np.mean(times[name]):.2f} |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1, default=float) + "\n")
        args.out.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
