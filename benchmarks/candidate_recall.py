"""Candidate recall: does some candidate lie within 0.15 m and 15 degrees of every chair?

Two inputs:

- ``--data DIR``: a rendered split (``DIR/annotations/*.json``, e.g. the synthetic test split);
  chairs count when at least 2 of their keypoints are visible (depth test).
- ``--scenes N``: layouts generated here with sampled cameras (no renderer: a keypoint counts as
  visible when it projects inside the image, so occlusion is ignored).

Detectors: ``gt`` feeds the noise-free ground-truth keypoints of every chair as ungrouped peaks
(``--feed visible`` or ``all`` in-image keypoints; maps rendered from the peaks, sigma 4 px,
stride 4); ``simulated`` uses ``seethrough_pgm.keypoints.SimulatedDetector`` at its defaults and
extracts peaks from its maps with ``peaks``' defaults (``--data`` only). The number of candidates per image is capped by
``--cap`` (``CandidateConfig.max_candidates``). ``--depth-scales ""`` and ``--explain-px none``
give the paper's stage (no depth hypotheses, lowest-``L`` cap) for a before/after comparison.

    python benchmarks/candidate_recall.py --scenes 100 --seed 7
    python benchmarks/candidate_recall.py --data data/test --detector simulated
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _generated(n: int, seed: int):
    """(camera, [(pose, kp2d [K,2], visible [K], bin)]) per generated image."""
    from seethrough_pgm.geometry import object_to_world
    from seethrough_pgm.objects import CHAIR_KEYPOINTS
    from seethrough_pgm.synth.models import model_from_id
    from seethrough_pgm.synth.scenes import FAMILIES, ModelPool, generate_scene, sample_camera

    pool = ModelPool(seed)
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        try:
            sc = generate_scene(rng, families=FAMILIES, pool=pool)
        except RuntimeError:
            continue
        cam = sample_camera(sc, rng)
        objs = []
        for o in sc.of_class("chair"):
            k3 = model_from_id(o.model_id).keypoints_of(CHAIR_KEYPOINTS)
            uv = cam.project(object_to_world(k3, o.pose.x, o.pose.z, o.pose.theta, o.pose.s))
            objs.append((o.pose.as_array(), uv, cam.in_image(uv), "n/a", None))
        yield cam, objs, None


def _dataset(root: Path):
    from seethrough_pgm.objects import CHAIR_KEYPOINTS
    from seethrough_pgm.schema import Annotation, load_json

    files = sorted((root / "annotations").glob("*.json"))
    if not files:
        raise SystemExit(f"no annotations under {root / 'annotations'}")
    for f in files:
        ann = Annotation.from_dict(load_json(f), where=str(f))
        objs = []
        for oa in ann.for_class("chair"):
            names = list(oa.keypoint_names)
            idx = [names.index(n) for n in CHAIR_KEYPOINTS]
            uv = oa.keypoints_2d[idx]
            vis = oa.visible_mask[idx] & ann.camera.in_image(uv)
            inimg = ann.camera.in_image(uv)
            objs.append((ann.scene.objects[oa.index].pose.as_array(), uv, vis, oa.occlusion_bin, inimg))
        yield ann.camera, objs, ann


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, help="rendered split with annotations/")
    src.add_argument("--scenes", type=int, help="generate this many layouts + cameras")
    ap.add_argument("--seed", type=int, default=7, help="seed of generated layouts")
    ap.add_argument("--detector", choices=("gt", "simulated"), default="gt")
    ap.add_argument("--feed", choices=("visible", "all"), default="visible",
                    help="gt detector: feed visible keypoints only, or all in-image ones")
    ap.add_argument("--cap", type=int, default=None,
                    help="candidates per image (max_candidates; default: the config's, 150)")
    ap.add_argument("--caps", type=str, default=None,
                    help="comma-separated caps measured in one run (coverage cap only): candidates are "
                         "generated uncapped and each cap applied afterwards, exactly as max_candidates "
                         "would; the top-level figures are the first cap's, every cap's under by_cap")
    ap.add_argument("--depth-scales", type=str, default=None,
                    help="comma-separated CandidateConfig.depth_scales (default: the config's)")
    ap.add_argument("--explain-px", type=str, default=None,
                    help="CandidateConfig.cap_explain_px: a number or 'none' (default: the config's)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=JSON",
                    help="another CandidateConfig field, e.g. --set cap_rule='\"explain\"' --set depth_step_m=null")
    ap.add_argument("--high-recall", action="store_true",
                    help="start from CandidateConfig.high_recall() instead of the defaults")
    ap.add_argument("--template-variance", type=float, default=None,
                    help="refit the chair template on 400 procedural chairs (seed 0) keeping this variance "
                         "(default: the shipped template)")
    ap.add_argument("--limit", type=int, default=None, help="at most this many images")
    ap.add_argument("--images", type=str, default=None, help="only these image indices (comma-separated)")
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    args = ap.parse_args(argv)

    from tqdm import tqdm

    from seethrough_pgm.candidates import CandidateConfig, generate_candidates, heatmaps_from_peaks
    from seethrough_pgm.keypoints import peaks as find_peaks
    from seethrough_pgm.objects import chair_class

    if args.template_variance is None:
        obj = chair_class(priors=False)
    else:
        from seethrough_pgm.objects import CHAIR_KEYPOINTS, procedural_models
        from seethrough_pgm.template import DeformableTemplate

        kp3, ids, _ = procedural_models("chair", 400, 0)
        tpl = DeformableTemplate(args.template_variance, CHAIR_KEYPOINTS, "chair").fit(kp3, ids)
        obj = chair_class(tpl)
    kw = {} if args.cap is None else {"max_candidates": args.cap}
    if args.depth_scales is not None:
        kw["depth_scales"] = tuple(float(v) for v in args.depth_scales.split(",") if v.strip())
    if args.explain_px is not None:
        kw["cap_explain_px"] = None if args.explain_px.lower() == "none" else float(args.explain_px)
    for item in args.set:
        key, _, val = item.partition("=")
        v = json.loads(val)
        kw[key.strip()] = tuple(v) if isinstance(v, list) else v
    cfg = CandidateConfig.high_recall(**kw) if args.high_recall else CandidateConfig(**kw)
    caps = [cfg.max_candidates]
    if args.caps:
        from dataclasses import replace

        from seethrough_pgm.candidates import _class_peaks, _coverage_rank

        if cfg.cap_explain_px is None or cfg.cap_rule != "coverage":
            raise SystemExit("--caps needs the coverage cap (cap_explain_px set, cap_rule 'coverage')")
        caps = [int(v) for v in args.caps.split(",") if v.strip()]
        cfg = replace(cfg, max_candidates=caps[0])
        gen_cfg = replace(cfg, max_candidates=10**9)
    else:
        gen_cfg = cfg
    if args.detector == "simulated":
        if args.data is None:
            raise SystemExit("--detector simulated needs --data (annotations)")
        from seethrough_pgm.keypoints import SimulatedDetector

        det = SimulatedDetector()
    it = _dataset(args.data) if args.data is not None else _generated(args.scenes, args.seed)
    hits = {cap: [] for cap in caps}
    n_cand = {cap: [] for cap in caps}
    bins, nvis, backonly, times, n_imgs, i_img = [], [], [], [], 0, -1
    wanted = None if args.images is None else {int(v) for v in args.images.split(",") if v.strip()}
    for cam, objs, ann in tqdm(it, desc="images", unit="img", total=args.limit or args.scenes, mininterval=2.0):
        if args.limit is not None and n_imgs >= args.limit:
            break
        i_img += 1
        if wanted is not None and i_img not in wanted:
            continue
        n_imgs += 1
        if args.detector == "gt":
            pk = [[] for _ in range(obj.n_keypoints)]
            for _, uv, vis, _, inimg in objs:
                feed = vis if args.feed == "visible" else (inimg if inimg is not None else vis)
                for k in np.flatnonzero(feed):
                    pk[k].append(uv[k])
            pk = [np.asarray(p, float).reshape(-1, 2) for p in pk]
            hm = heatmaps_from_peaks(pk, obj.channels, cam.size, sigma=4.0, stride=4)
        else:
            hm = det.heatmaps(ann).select(obj.channels, cls="chair" if det.cls == "chair" else None)
            pk = find_peaks(hm)  # the keypoint stage's default threshold and NMS radius
        t0 = time.perf_counter()
        c_all = generate_candidates(obj, cam, pk, hm, gen_cfg)
        if args.caps:
            # the coverage cap of _merge, applied to the uncapped survivors (sorted by L)
            rk = _coverage_rank(c_all.keypoints_2d, _class_peaks(obj, pk, hm, cfg.max_peaks), float(cfg.cap_explain_px))
            order = np.argsort(rk, kind="stable")
        times.append(time.perf_counter() - t0)
        for cap in caps:
            c = c_all if not args.caps or len(c_all) <= cap else c_all.select(np.sort(order[:cap]))
            n_cand[cap].append(len(c))
            for pose, _, vis, _, _ in objs:
                if vis.sum() < 2:
                    continue
                d = np.hypot(c.x - pose[0], c.z - pose[1])
                a = np.abs(_wrap(c.theta - pose[2]))
                hits[cap].append(bool(np.any((d < 0.15) & (a < math.radians(15)))))
        for _pose, _, vis, b, _ in objs:
            if vis.sum() < 2:
                continue
            bins.append(b)
            nvis.append(int(vis.sum()))
            backonly.append(bool(vis[:2].all() and not vis[2:].any()))
    by_cap = {cap: _summary(np.asarray(hits[cap]), np.asarray(n_cand[cap]), np.asarray(bins), np.asarray(nvis),
                            np.asarray(backonly, bool)) for cap in caps}
    res = {
        "source": str(args.data) if args.data else f"generated layouts, seed {args.seed}",
        "detector": args.detector, "feed": args.feed if args.detector == "gt" else None,
        "images": n_imgs, "chairs_with_2_visible_keypoints": int(len(bins)),
        "recall_0.15m_15deg": by_cap[caps[0]]["recall_0.15m_15deg"],
        "cap_per_image": cfg.max_candidates,
        "depth_scales": list(cfg.depth_scales),
        "cap_explain_px": cfg.cap_explain_px,
        "template_components": int(obj.n_shape),
        "preset": "high_recall" if args.high_recall else None,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
        "seconds_per_image_mean": round(float(np.mean(times)), 3),
    }
    res.update({k: v for k, v in by_cap[caps[0]].items() if k != "recall_0.15m_15deg"})
    if args.caps:
        res["caps_note"] = ("generated uncapped, each cap applied afterwards (the coverage cap of "
                            "CandidateConfig.max_candidates); seconds are the uncapped run's")
        res["by_cap"] = {str(cap): by_cap[cap] for cap in caps}
    print(json.dumps(res, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


def _summary(hits, n_cand, bins, nvis, backonly) -> dict:
    """Recall figures of one cap."""
    res = {
        "recall_0.15m_15deg": round(float(hits.mean()), 4) if len(hits) else None,
        "candidates_per_image_mean": round(float(np.mean(n_cand)), 1),
        "candidates_per_image_max": int(np.max(n_cand)),
    }
    res["recall_by_visible_keypoints"] = {
        (f"{k}" if k < 6 else "6+"): {"chairs": int(m.sum()), "recall": round(float(hits[m].mean()), 4)}
        for k in range(2, 7) for m in [(nvis == k) if k < 6 else (nvis >= 6)] if m.any()
    }
    res["back_top_corners_only"] = {"chairs": int(backonly.sum()),
                                    "recall": round(float(hits[backonly].mean()), 4) if backonly.any() else None,
                                    "recall_of_the_others": round(float(hits[~backonly].mean()), 4) if (~backonly).any() else None}
    if len(set(bins.tolist()) - {"n/a"}):
        res["recall_by_occlusion_bin"] = {
            b: {"chairs": int((bins == b).sum()), "recall": round(float(hits[bins == b].mean()), 4)}
            for b in ("low", "medium", "heavy") if (bins == b).any()
        }
    return res


if __name__ == "__main__":
    raise SystemExit(main())
