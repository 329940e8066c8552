"""Per-stage time of ``seethrough run`` on 320x240 images (goal: under 2 s per image).

Renders ``--n`` synthetic images (not timed), then for each runs what ``seethrough run`` runs:
the camera from known intrinsics and pitch (``Camera.from_intrinsics``; ``--estimate`` times
``estimate_camera`` instead), the shipped detector, peaks, candidates, inference (rounds of
MAP + refit) and the outputs (mockup.json, overlay.png, topview.png, mockup.obj). The first
image is a warm-up and is not counted. The reference run in the same process is the ablated
pipeline (``--no-pairwise --iterations 1``) on the same images; the table gives the median and
the 95th percentile per stage, and the ratio of the medians.

``--data DIR`` times a dataset written by ``seethrough synth`` instead: the ``--n`` images with
the most chairs (ties by index), with their own cameras (plus one warm-up image not counted).

    python benchmarks/pipeline_timing.py --n 6
    python benchmarks/pipeline_timing.py --data data/test --n 50 --json timing.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=6)
    ap.add_argument("--seed", type=int, default=9100)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--estimate", action="store_true", help="time estimate_camera as the camera stage")
    ap.add_argument("--solver", default="hybrid", help="the config's default solver")
    ap.add_argument("--weights", help="detector weights (default: the shipped ones)")
    ap.add_argument("--data", type=Path, help="a dataset folder: time its N images with the most chairs")
    ap.add_argument("--json", type=Path, help="also write the per-image timings here")
    ap.add_argument("--simulated-maps", action="store_true",
                    help="time the network's forward pass as 'detect' but feed the later stages "
                         "the SIMULATED detector's maps of the same image (realistic candidate "
                         "counts while the network is weak)")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from seethrough_pgm.camera import Camera
    from seethrough_pgm.cli.run import write_outputs
    from seethrough_pgm.config import InferenceConfig
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.pipeline import SeeThrough
    from seethrough_pgm.synth.render import sample_image

    if args.data is not None:
        from seethrough_pgm.synth.dataset import SynthDataset

        ds = SynthDataset(args.data)
        anns = [ds.annotation(i) for i in range(len(ds))]
        chairs = [sum(o.cls == "chair" for o in a.scene.objects) for a in anns]
        order = sorted(range(len(ds)), key=lambda i: (-chairs[i], i))[: args.n]
        # the warm-up is the image with the fewest chairs, so it does not cost a slot
        warm = min(range(len(ds)), key=lambda i: (chairs[i], i))
        images = [types.SimpleNamespace(image=ds.image(i), annotation=anns[i], index=i)
                  for i in [warm, *order]]
    else:
        images = [sample_image(args.seed + i) for i in range(args.n + 1)]
    chair = ObjectClass.load("chair")
    from seethrough_pgm.keypoints import KeypointDetector

    det = KeypointDetector.load(args.weights) if args.weights else KeypointDetector.load_default()
    from seethrough_pgm.keypoints import SimulatedDetector

    sim = SimulatedDetector(seed=1)
    runs = {
        "full": SeeThrough([chair], detector=det, config=InferenceConfig(solver=args.solver)),
        "reference (no pairwise, 1 round)": SeeThrough(
            [chair], detector=det, config=InferenceConfig(solver=args.solver, pairwise=False, iterations=1)),
    }
    table, p95, per_image = {}, {}, {}
    for name, st in runs.items():
        rows = []
        for k, r in enumerate(images):
            img, cam0 = r.image, r.annotation.camera
            tm = {}
            t = time.perf_counter()
            if args.estimate:
                from seethrough_pgm.camera_estimation import estimate_camera

                cam = estimate_camera(img, K=cam0.K, warn=False).camera
            else:
                a = cam0.angles()
                cam = Camera.from_intrinsics(cam0.K, cam0.width, cam0.height, pitch_deg=a["pitch_deg"],
                                             height_m=1.8)
            tm["camera"] = time.perf_counter() - t
            if args.simulated_maps:
                t = time.perf_counter()
                det.heatmaps(img)
                tm["detect"] = time.perf_counter() - t
                stage = st.propose(sim.heatmaps(r.annotation), cam)
                m = st.select(stage, cam)
                tm.update({k: v for k, v in m.inference["timings"].items() if k != "detect"})
            else:
                m = st.predict(img, cam)
                tm.update(m.inference["timings"])
            t = time.perf_counter()
            with tempfile.TemporaryDirectory() as d:
                write_outputs(Path(d), img, m, cam, st.object_classes)
            tm["outputs"] = time.perf_counter() - t
            tm["total"] = sum(tm.values())
            if k > 0:
                rows.append(tm)
        per_image[name] = rows
        table[name] = {key: float(np.median([r[key] for r in rows])) for key in rows[0]}
        p95[name] = {key: float(np.percentile([r[key] for r in rows], 95)) for key in rows[0]}
    stages = list(next(iter(table.values())))
    source = (f"the {args.n} images of {args.data} with the most chairs" if args.data is not None
              else f"{args.n} images (seed {args.seed})")
    print(f"# seethrough run, 320x240, {source}, {args.threads} torch thread(s), solver {args.solver}"
          + (", later stages on SIMULATED maps" if args.simulated_maps else ""))
    print("| stage | " + " | ".join(f"{n} median | {n} p95" for n in table) + " | ratio (median) |")
    print("|---|" + "---|" * (2 * len(table) + 1))
    full, ref = table["full"], table["reference (no pairwise, 1 round)"]
    for s in stages:
        print(f"| {s} | " + " | ".join(f"{table[n][s]:.3f} s | {p95[n][s]:.3f} s" for n in table)
              + f" | {full[s] / max(ref[s], 1e-9):.2f} |")
    print(f"\nfull pipeline: median {full['total']:.2f} s, p95 {p95['full']['total']:.2f} s per image")
    if args.json is not None:
        args.json.write_text(json.dumps({
            "source": source, "solver": args.solver, "threads": args.threads,
            "images": [getattr(r, "index", None) for r in images[1:]],
            "median": table, "p95": p95, "per_image": per_image}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
