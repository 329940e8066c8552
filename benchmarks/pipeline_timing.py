"""Per-stage time of ``seethrough run`` on 320x240 images (goal: p95 under 1.5 s per image).

Renders ``--n`` synthetic images (not timed), then for each runs what ``seethrough run`` runs:
the camera from known intrinsics and pitch (``Camera.from_intrinsics``; ``--estimate`` times
``estimate_camera`` instead), the shipped detector, peaks, candidates, inference (rounds of
MAP + refit) and the outputs (mockup.json, overlay.png, topview.png, mockup.obj). The first
image is a warm-up and is not counted. The reference run in the same process is the ablated
pipeline (``--no-pairwise --iterations 1``) on the same images; the table gives the median and
the 95th percentile per stage, and the ratio of the medians. ``inference`` splits into
``solve`` (the MAP solver's time, summed over the rounds) and ``inference_rest`` (refits,
unaries, graphs); ``total_cpu`` is the process's CPU time for the image (on a loaded machine
wall time counts the waits for a core, CPU time does not).

``--data DIR`` times a dataset written by ``seethrough synth`` instead: the ``--n`` images with
the most chairs (ties by index), with their own cameras (plus one warm-up image not counted).

``--baseline-tree DIR`` (a checkout of older code, e.g. ``git worktree add DIR REV``) also times
the full pipeline of that code on the same images, in a worker process started beside this
one (``PYTHONPATH=DIR``), image by image in alternating order so that load drifts hit both
alike; it adds its median and p95 per stage, the speed-ups, and how often both select the same
chairs (same count; same poses within 1 cm and 1 degree).

    python benchmarks/pipeline_timing.py --n 6
    python benchmarks/pipeline_timing.py --data data/test --n 50 --json timing.json
    python benchmarks/pipeline_timing.py --data data/test --n 50 --baseline-tree ../ref
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

REFERENCE = "reference (no pairwise, 1 round)"


def _images(args):
    from seethrough_pgm.synth.render import sample_image

    if args.data is None:
        return [sample_image(args.seed + i) for i in range(args.n + 1)]
    from seethrough_pgm.synth.dataset import SynthDataset

    ds = SynthDataset(args.data)
    anns = [ds.annotation(i) for i in range(len(ds))]
    chairs = [sum(o.cls == "chair" for o in a.scene.objects) for a in anns]
    order = sorted(range(len(ds)), key=lambda i: (-chairs[i], i))[: args.n]
    # the warm-up is the image with the fewest chairs, so it does not cost a slot
    warm = min(range(len(ds)), key=lambda i: (chairs[i], i))
    return [types.SimpleNamespace(image=ds.image(i), annotation=anns[i], index=i, chairs=chairs[i])
            for i in [warm, *order]]


class _Runner:
    """One pipeline configuration, timed per image as ``seethrough run`` runs it."""

    def __init__(self, args, config_kw) -> None:
        from seethrough_pgm.config import InferenceConfig
        from seethrough_pgm.keypoints import KeypointDetector, SimulatedDetector
        from seethrough_pgm.objects import ObjectClass
        from seethrough_pgm.pipeline import SeeThrough

        self.args = args
        self.det = KeypointDetector.load(args.weights) if args.weights else KeypointDetector.load_default()
        self.sim = SimulatedDetector(seed=1)
        self.st = SeeThrough([ObjectClass.load("chair")], detector=self.det,
                             config=InferenceConfig(solver=args.solver, **config_kw))

    def __call__(self, r) -> dict:
        from seethrough_pgm.camera import Camera
        from seethrough_pgm.cli.run import write_outputs

        args, st = self.args, self.st
        img, cam0 = r.image, r.annotation.camera
        tm = {}
        cpu = time.process_time()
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
            self.det.heatmaps(img)
            tm["detect"] = time.perf_counter() - t
            stage = st.propose(self.sim.heatmaps(r.annotation), cam)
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
        tm["total_cpu"] = time.process_time() - cpu
        tm["solve"] = float(sum(s.get("time_solve", 0.0) for s in m.inference["rounds"]))
        tm["inference_rest"] = tm["inference"] - tm["solve"]
        poses = [[o.pose.x, o.pose.z, o.pose.theta] for o in m.objects]
        return {"times": tm, "poses": poses}


def _worker(args) -> int:
    """Serve ``_Runner`` on image indices read from stdin (one JSON line out per index)."""
    import torch

    torch.set_num_threads(args.threads)
    images = {r.index: r for r in _images(args)}
    run = _Runner(args, {})
    for line in sys.stdin:
        out = run(images[int(line)])
        print(json.dumps(out), flush=True)
    return 0


def _same(a, b) -> bool:
    if len(a) != len(b):
        return False
    if not a:
        return True
    a, b = np.asarray(a), np.asarray(b)
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
    dth = np.abs((a[:, None, 2] - b[None, :, 2] + np.pi) % (2 * np.pi) - np.pi)
    m = (d < 0.01) & (dth < np.radians(1.0))
    return bool(m.any(1).all() and m.any(0).all())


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
    ap.add_argument("--baseline-tree", type=Path,
                    help="a checkout of older code: time its full pipeline beside this one")
    ap.add_argument("--no-reference", action="store_true",
                    help="skip the no-pairwise, one-round reference run")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return _worker(args)

    import torch

    torch.set_num_threads(args.threads)
    images = _images(args)
    runs = {"full": _Runner(args, {})}
    if not args.no_reference:
        runs[REFERENCE] = _Runner(args, {"pairwise": False, "iterations": 1})
    base = None
    if args.baseline_tree is not None:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--n", str(args.n),
               "--seed", str(args.seed), "--threads", str(args.threads), "--solver", args.solver]
        for flag, v in (("--data", args.data), ("--weights", args.weights)):
            if v is not None:
                cmd += [flag, str(Path(v).resolve())]
        cmd += ["--estimate"] * args.estimate + ["--simulated-maps"] * args.simulated_maps
        env = dict(os.environ, PYTHONPATH=str(args.baseline_tree.resolve()))
        base = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                                cwd=str(args.baseline_tree.resolve()))
    bname = f"baseline {args.baseline_tree}" if base is not None else None

    def run_base(r):
        base.stdin.write(f"{r.index}\n")
        base.stdin.flush()
        return json.loads(base.stdout.readline())

    names = list(runs) + ([bname] if base is not None else [])
    per_image = {n: [] for n in names}
    poses = {n: [] for n in names}
    for k, r in enumerate(images):
        order = names if k % 2 == 0 else names[::-1]
        for n in order:
            out = run_base(r) if n == bname else runs[n](r)
            if k > 0:
                per_image[n].append(out["times"])
                poses[n].append(out["poses"])
        if k > 0 and base is not None:
            print(f"image {getattr(r, 'index', k)}: " + ", ".join(
                f"{n} {per_image[n][-1]['total']:.2f} s" for n in (("full", bname))), flush=True)
    if base is not None:
        base.stdin.close()
        base.wait()
    table = {n: {key: float(np.median([x[key] for x in rows])) for key in rows[0]} for n, rows in per_image.items()}
    p95 = {n: {key: float(np.percentile([x[key] for x in rows], 95)) for key in rows[0]}
           for n, rows in per_image.items()}
    stages = list(table["full"])
    source = (f"the {args.n} images of {args.data} with the most chairs" if args.data is not None
              else f"{args.n} images (seed {args.seed})")
    print(f"# seethrough run, 320x240, {source}, {args.threads} torch thread(s), solver {args.solver}"
          + (", later stages on SIMULATED maps" if args.simulated_maps else ""))
    cols = list(table)
    head = "| stage | " + " | ".join(f"{n} median | {n} p95" for n in cols)
    if REFERENCE in table:
        head += " | full / reference (median)"
    if bname:
        head += f" | speed-up vs {bname} (median) | speed-up (p95)"
    print(head + " |")
    print("|---|" + "---|" * (head.count("|") - 2))
    full = table["full"]
    for s in stages:
        line = f"| {s} | " + " | ".join(f"{table[n][s]:.3f} s | {p95[n][s]:.3f} s" for n in cols)
        if REFERENCE in table:
            line += f" | {full[s] / max(table[REFERENCE][s], 1e-9):.2f}"
        if bname:
            line += (f" | {table[bname][s] / max(full[s], 1e-9):.2f}"
                     f" | {p95[bname][s] / max(p95['full'][s], 1e-9):.2f}")
        print(line + " |")
    print(f"\nfull pipeline: median {full['total']:.2f} s, p95 {p95['full']['total']:.2f} s per image")
    same = None
    if bname:
        cnt = float(np.mean([len(a) == len(b) for a, b in zip(poses["full"], poses[bname], strict=True)]))
        same = float(np.mean([_same(a, b) for a, b in zip(poses["full"], poses[bname], strict=True)]))
        print(f"against {bname}: same number of objects on {cnt:.0%} of the images, "
              f"the same objects (1 cm, 1 degree) on {same:.0%}")
        same = {"count": cnt, "poses": same}
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "source": source, "solver": args.solver, "threads": args.threads,
            "baseline_tree": str(args.baseline_tree) if bname else None,
            "images": [getattr(r, "index", None) for r in images[1:]],
            "median": table, "p95": p95, "per_image": per_image, "poses": poses,
            "same_as_baseline": same}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
