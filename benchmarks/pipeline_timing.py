"""Per-stage time of ``seethrough run`` on 320x240 images (goal: under 2 s per image).

Renders ``--n`` synthetic images (not timed), then for each runs what ``seethrough run`` runs:
the camera from known intrinsics and pitch (``Camera.from_intrinsics``; ``--estimate`` times
``estimate_camera`` instead), the shipped detector, peaks, candidates, inference (rounds of
MAP + refit) and the outputs (mockup.json, overlay.png, topview.png, mockup.obj). The first
image is a warm-up and is not counted. The reference run in the same process is the ablated
pipeline (``--no-pairwise --iterations 1``) on the same images; the table gives the ratio.

    python benchmarks/pipeline_timing.py --n 6
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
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
    table = {}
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
        table[name] = {key: float(np.median([r[key] for r in rows])) for key in rows[0]}
    stages = list(next(iter(table.values())))
    print(f"# seethrough run, 320x240, median over {args.n} images (seed {args.seed}), "
          f"{args.threads} torch thread(s), solver {args.solver}"
          + (", later stages on SIMULATED maps" if args.simulated_maps else ""))
    print("| stage | " + " | ".join(table) + " | ratio |")
    print("|---|" + "---|" * (len(table) + 1))
    full, ref = table["full"], table["reference (no pairwise, 1 round)"]
    for s in stages:
        print(f"| {s} | " + " | ".join(f"{table[n][s]:.3f} s" for n in table)
              + f" | {full[s] / max(ref[s], 1e-9):.2f} |")
    print(f"\nfull pipeline: {full['total']:.2f} s per image = {full['total'] / 2.0:.2f} x the 2 s goal")
    return 0


if __name__ == "__main__":
    sys.exit(main())
