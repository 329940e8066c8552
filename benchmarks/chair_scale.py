"""Recall and LocAng F1 against chair size: every chair of a scene scaled by s (issue 20, item 5).

The same scenes and cameras for every scale: layouts from ``generate_scene`` (all families,
the held-out one included) and a camera from ``sample_camera``, both seeded per scene; every
chair's pose scale ``s`` is multiplied by each factor (0.7 ... 1.3 by default), the rest of the
scene is left as it is. Objects that come within 0.3 m of the camera plane at any factor are
removed (as ``sample_view`` does), and so is every chair that collides with another object at any
factor (collision boxes, ``interpenetrating_pairs``), at every factor alike, so each factor
renders the same objects. One room (``fit_room`` around the largest factor's scene) and one
appearance seed per scene. Scenes left without a chair are skipped (for every factor).

Per image: the simulated detector's maps (``SimulatedDetector().heatmaps(annotation)``), the
pipeline ``SeeThrough(detector=sim).predict_heatmaps(maps, true camera)`` (shipped inference
config), scored as ``evaluation.study.evaluate_study`` does (``object_rows`` into an
``ObjectTable``; LocAng P/R/F1 at tau_J 0.25, 30 degrees), and candidate recall as
``benchmarks/candidate_recall.py`` defines it (a candidate within 0.15 m and 15 degrees of a chair
with at least 2 visible keypoints) on the pipeline's own candidates. Each candidate config
(``--configs``: ``default`` = ``CandidateConfig()``, ``all_sizes`` = ``CandidateConfig.all_sizes()``,
``high_recall``) runs on the same maps, interleaved per image, so the time ratio is within one
process.

    OMP_NUM_THREADS=1 python benchmarks/chair_scale.py --n 14 --out benchmarks/results/chair_scale_sim.json
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

SCALES = (0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def scaled(objects, f: float):
    """The objects with every chair's pose scale multiplied by ``f``."""
    from seethrough_pgm.schema import Pose, SceneObject

    out = []
    for o in objects:
        if o.cls == "chair":
            p = o.pose
            o = SceneObject(o.cls, Pose(p.x, p.z, p.theta, p.s * f), o.dims, o.model_id, o.style, o.score)
        out.append(o)
    return tuple(out)


def scenes(n: int, seed: int, scales, size):
    """Yield ``(index, camera, {factor: Scene})``: ``n`` usable scenes, the same objects at every factor."""
    from seethrough_pgm.schema import Scene
    from seethrough_pgm.synth.scenes import (
        FAMILIES,
        ModelPool,
        fit_room,
        generate_scene,
        interpenetrating_pairs,
        sample_camera,
    )

    pool = ModelPool(seed)
    got, i, dropped = 0, -1, {"chairs_colliding": 0, "near_camera": 0, "scenes_without_chairs": 0}
    while got < n:
        i += 1
        rng = np.random.default_rng([seed, i])
        try:
            sc = generate_scene(rng, families=FAMILIES, pool=pool)
        except RuntimeError:
            continue
        cam = sample_camera(sc, rng, *size)
        objs = list(sc.objects)
        # too close to the camera at any factor (sample_view's rule)
        keep = []
        for j, o in enumerate(objs):
            bad = False
            for f in scales:
                z = cam.depth(scaled([o], f)[0].box3d())
                bad |= bool(z.max() > 0 and z.min() < 0.3)
            (dropped.__setitem__("near_camera", dropped["near_camera"] + 1) if bad else keep.append(j))
        objs = [objs[j] for j in keep]
        # chairs colliding with anything at any factor: removed at every factor
        bad = set()
        for f in scales:
            for a, b in interpenetrating_pairs(Scene(scaled(objs, f)), 0.0):
                for k in (a, b):
                    if objs[k].cls == "chair":
                        bad.add(k)
                        break
                else:
                    bad.add(a)
        dropped["chairs_colliding"] += len(bad)
        objs = [o for k, o in enumerate(objs) if k not in bad]
        if not any(o.cls == "chair" for o in objs):
            dropped["scenes_without_chairs"] += 1
            continue
        room = fit_room(Scene(scaled(objs, max(scales)), None, sc.layout), cam, rng).room
        yield i, cam, {f: Scene(scaled(objs, f), room, sc.layout, i) for f in scales}, dropped
        got += 1


def candidate_hits(cands, ann):
    """Per chair with >= 2 visible keypoints: (is a candidate within 0.15 m and 15 degrees?,
    visible keypoints)."""
    from seethrough_pgm.objects import CHAIR_KEYPOINTS

    out = []
    for oa in ann.for_class("chair"):
        names = list(oa.keypoint_names)
        idx = [names.index(k) for k in CHAIR_KEYPOINTS]
        uv = oa.keypoints_2d[idx]
        vis = oa.visible_mask[idx] & ann.camera.in_image(uv)
        if vis.sum() < 2:
            continue
        pose = ann.scene.objects[oa.index].pose
        if cands is None or len(cands) == 0:
            out.append((False, int(vis.sum())))
            continue
        d = np.hypot(cands.x - pose.x, cands.z - pose.z)
        a = np.abs(_wrap(cands.theta - pose.theta))
        out.append((bool(np.any((d < 0.15) & (a < math.radians(15)))), int(vis.sum())))
    return out


def score_into(table, image: int, mockup, ann) -> None:
    """One image into an ObjectTable, as ``evaluate_study`` scores a cached mockup."""
    from seethrough_pgm.evaluation.measures import object_rows, symmetry_order
    from seethrough_pgm.evaluation.metrics import SceneObjects
    from seethrough_pgm.schema import Scene
    from seethrough_pgm.synth.occlusion import box_corners, occlusion_bins, occlusion_of_boxes
    from seethrough_pgm.visualize import box_corners_3d

    scene, cam = ann.scene, ann.camera
    keep_idx = [a.index for a in ann.objects if scene.objects[a.index].cls == "chair"]
    bins_of = {a.index: a.occlusion_bin for a in ann.objects}
    gt = SceneObjects.from_scene(Scene(tuple(scene.objects[j] for j in keep_idx)))
    orders = [symmetry_order(c, scene.objects[j].dims) for c, j in zip(gt.classes, keep_idx, strict=True)]
    res = mockup.scene_objects()._keep(("chair",))
    own = occlusion_bins(occlusion_of_boxes(cam, box_corners_3d(res.boxes), box_corners(scene.objects))) \
        if len(res) else []
    rows = object_rows(res, gt, cam, truth_orders=orders)
    table.add_image(image, rows, res.classes, gt.classes, [bins_of[j] for j in keep_idx], own, "in_family")


def make_config(name: str, cap: int | None):
    from seethrough_pgm.candidates import CandidateConfig

    if name == "default":
        cfg = CandidateConfig()
    elif name in ("all_sizes", "high_recall"):
        cfg = getattr(CandidateConfig, name)()
    else:  # FIELD=JSON;FIELD=JSON on top of the defaults (diagnostics)
        kw = {}
        for item in name.split(";"):
            key, _, val = item.partition("=")
            v = json.loads(val)
            kw[key.strip()] = tuple(v) if isinstance(v, list) else v
        cfg = CandidateConfig(**kw)
    return cfg if cap is None else replace(cfg, max_candidates=cap)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=14, help="scenes (each rendered at every scale)")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--size", type=str, default="320x240")
    ap.add_argument("--scales", type=str, default=",".join(map(str, SCALES)))
    ap.add_argument("--configs", type=str, default="default,all_sizes",
                    help="candidate configs, comma-separated: default, all_sizes, high_recall")
    ap.add_argument("--candidates-only", action="store_true",
                    help="candidate recall only (generate_candidates, no inference, no LocAng)")
    ap.add_argument("--cap", type=int, default=None, help="override max_candidates of every config")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None, help="PNG (default: --out with .png)")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from seethrough_pgm.candidates import generate_candidates
    from seethrough_pgm.evaluation.measures import ObjectTable
    from seethrough_pgm.keypoints import SimulatedDetector
    from seethrough_pgm.objects import chair_class
    from seethrough_pgm.pipeline import SeeThrough
    from seethrough_pgm.schema import Annotation
    from seethrough_pgm.synth.render import _drop_out_of_view, render_scene

    W, H = (int(v) for v in args.size.lower().split("x"))
    scales = tuple(float(v) for v in args.scales.split(","))
    names = [c.strip() for c in args.configs.split("|" if "|" in args.configs else ",") if c.strip()]
    cfgs = {nm: make_config(nm, args.cap) for nm in names}
    sim = SimulatedDetector()
    obj = chair_class(priors=False)
    pipes = {nm: SeeThrough(["chair"], detector=sim, candidate_config=c) for nm, c in cfgs.items()}
    hits = {nm: {f: [] for f in scales} for nm in names}
    tables = {nm: {f: ObjectTable() for f in scales} for nm in names}
    secs = {nm: {f: [] for f in scales} for nm in names}
    ncand = {nm: {f: [] for f in scales} for nm in names}
    tpipe = {nm: {f: [] for f in scales} for nm in names}
    nchairs = {f: 0 for f in scales}
    t_start = time.perf_counter()
    dropped = {}
    for k, (i, cam, by_f, drop) in enumerate(scenes(args.n, args.seed, scales, (W, H))):
        dropped = dict(drop)
        for f in scales:
            res = _drop_out_of_view(render_scene(by_f[f], cam, rng=int(1000 * args.seed + i)))
            a = res.annotation
            ann = Annotation(a.scene, a.camera, a.objects, a.image, int(1000 * args.seed + i), a.extras)
            nchairs[f] += len(ann.for_class("chair"))
            hm = sim.heatmaps(ann)
            for nm in names:
                t0 = time.perf_counter()
                if args.candidates_only:
                    hmc = hm.select(obj.channels, cls="chair" if sim.cls == "chair" else None)
                    from seethrough_pgm.keypoints import peaks as find_peaks

                    c = generate_candidates(obj, cam, find_peaks(hmc), hmc, pipes[nm].candidate_config)
                    secs[nm][f].append(time.perf_counter() - t0)
                else:
                    mk, det = pipes[nm].predict_heatmaps(hm, cam, return_details=True)
                    secs[nm][f].append(float(mk.inference["timings"]["candidates"]))
                    tpipe[nm][f].append(time.perf_counter() - t0)
                    c = det["candidates"]["chair"]
                    score_into(tables[nm][f], k, mk, ann)
                ncand[nm][f].append(len(c))
                hits[nm][f].extend(candidate_hits(c, ann))
        print(f"scene {k + 1}/{args.n} (index {i}) {time.perf_counter() - t_start:.0f} s", flush=True)

    out = {"command": "python benchmarks/chair_scale.py " + " ".join(argv or __import__("sys").argv[1:]),
           "scenes": args.n, "seed": args.seed, "size": [W, H], "scales": list(scales),
           "detector": "SimulatedDetector() defaults", "dropped": dropped,
           "chairs_annotated_per_scale": {str(f): nchairs[f] for f in scales},
           "candidates_only": bool(args.candidates_only),
           "configs": {nm: {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(c).items()}
                       for nm, c in cfgs.items()},
           "seconds_total": round(time.perf_counter() - t_start, 1), "by_config": {}}
    base = names[0]
    for nm in names:
        rows = {}
        for f in scales:
            hv = np.asarray(hits[nm][f], int).reshape(-1, 2)
            h, nv = hv[:, 0].astype(bool), hv[:, 1]
            r = {"chairs_2_visible": int(len(h)),
                 "candidate_recall": round(float(h.mean()), 4) if len(h) else None,
                 "candidates_per_image": round(float(np.mean(ncand[nm][f])), 1),
                 "candidate_seconds_mean": round(float(np.mean(secs[nm][f])), 3),
                 "candidate_recall_by_visible_keypoints": {
                     lab: {"chairs": int(m.sum()), "recall": round(float(h[m].mean()), 4)}
                     for lab, m in (("2-3", nv <= 3), ("4-5", (nv >= 4) & (nv <= 5)), ("6+", nv >= 6)) if m.any()}}
            if not args.candidates_only:
                r["pipeline_seconds_mean"] = round(float(np.mean(tpipe[nm][f])), 3)
                m = tables[nm][f].measures()
                r["locang"] = {k: round(v, 4) for k, v in m["locang"].items()}
                r["loc_f1"] = round(m["loc"]["f1"], 4)
                r["n_result"], r["n_truth"] = m["n_result"], m["n_truth"]
            rows[str(f)] = r
        tot = float(np.sum([np.sum(secs[nm][f]) for f in scales]))
        tot0 = float(np.sum([np.sum(secs[base][f]) for f in scales]))
        out["by_config"][nm] = {"per_scale": rows, "candidate_seconds_total": round(tot, 1),
                                "candidate_time_ratio_to_" + base: round(tot / tot0, 3) if tot0 else None}
    txt = json.dumps(out, indent=1)
    print(txt)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(txt + "\n")
        _plot(out, args.plot or args.out.with_suffix(".png"))
    return 0


def _plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scales = res["scales"]
    keys = [("candidate_recall", "candidate recall (0.15 m, 15 deg)")]
    if not res["candidates_only"]:
        keys.append(("locang_f1", "LocAng F1"))
    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.6), squeeze=False)
    for ax, (key, title) in zip(axes[0], keys, strict=True):
        for nm, d in res["by_config"].items():
            ys = [d["per_scale"][str(f)]["locang"]["f1"] if key == "locang_f1"
                  else d["per_scale"][str(f)][key] for f in scales]
            ax.plot(scales, ys, marker="o", label=nm)
        ax.set_xlabel("chair scale")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"{res['scenes']} scenes x {len(scales)} scales, simulated detector, {res['size'][0]}x{res['size'][1]}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
