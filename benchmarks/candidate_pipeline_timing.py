"""The whole pipeline with today's candidate stage against an older one, in the same process.

For each image (the ``--n`` images of ``--data`` with the most chairs, as
``benchmarks/pipeline_timing.py --data`` picks them, plus one warm-up image not counted) it runs
``SeeThrough.predict`` twice, once with the working tree's ``seethrough_pgm.candidates`` and once
with the candidate package of git revision ``--baseline`` (read with ``git show``, imported under
another name; the record type and everything outside the candidate stage are today's), the
order alternating from image to image so that load drifts hit both alike. It prints the median
and the 95th percentile per stage of both and their ratios, and how often both runs select the
same number of chairs.

    python benchmarks/candidate_pipeline_timing.py --data data/test --n 50 --baseline 3cb5bf6
"""

from __future__ import annotations

import argparse
import importlib
import json
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PKG = "seethrough_pgm/candidates"


def load_baseline(rev: str, where: Path) -> types.ModuleType:
    """The candidate package of revision ``rev`` as the module ``_candidates_<rev>``."""
    name = "_candidates_" + "".join(ch for ch in rev if ch.isalnum())
    files = subprocess.run(["git", "ls-tree", "--name-only", f"{rev}:{PKG}"], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.split()
    d = where / name
    d.mkdir(parents=True)
    for f in files:
        if not f.endswith(".py"):
            continue
        src = subprocess.run(["git", "show", f"{rev}:{PKG}/{f}"], cwd=ROOT, check=True, capture_output=True,
                             text=True).stdout
        # the record stays today's (one Candidates type downstream); the rest is the old code
        src = src.replace("seethrough_pgm.candidates.record", "@RECORD@")
        src = src.replace("seethrough_pgm.candidates.", name + ".").replace("seethrough_pgm.candidates import",
                                                                             name + " import")
        (d / f).write_text(src.replace("@RECORD@", "seethrough_pgm.candidates.record"))
    sys.path.insert(0, str(where))
    return importlib.import_module(name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="a dataset folder written by seethrough synth")
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--baseline", default="3cb5bf6", help="git revision of the older candidate stage")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--solver", default="hybrid")
    ap.add_argument("--json", type=Path, help="also write the per-image timings here")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    import seethrough_pgm.pipeline as pipeline
    from seethrough_pgm.config import InferenceConfig
    from seethrough_pgm.keypoints import KeypointDetector
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.synth.dataset import SynthDataset
    from seethrough_pgm.world.camera import Camera

    with tempfile.TemporaryDirectory() as tmp:
        old = load_baseline(args.baseline, Path(tmp))
        variants = {
            "today": (pipeline.generate_candidates, pipeline.refine_candidates),
            f"baseline {args.baseline}": (old.generate_candidates, old.refine_candidates),
        }
        ds = SynthDataset(args.data)
        anns = [ds.annotation(i) for i in range(len(ds))]
        chairs = [sum(o.cls == "chair" for o in a.scene.objects) for a in anns]
        order = sorted(range(len(ds)), key=lambda i: (-chairs[i], i))[: args.n]
        warm = min(range(len(ds)), key=lambda i: (chairs[i], i))
        st = pipeline.SeeThrough([ObjectClass.load("chair")], detector=KeypointDetector.load_default(),
                                 config=InferenceConfig(solver=args.solver))
        rows = {v: [] for v in variants}
        selected = {v: [] for v in variants}
        for k, i in enumerate([warm, *order]):
            img, cam0 = ds.image(i), anns[i].camera
            a = cam0.angles()
            cam = Camera.from_intrinsics(cam0.K, cam0.width, cam0.height, pitch_deg=a["pitch_deg"], height_m=1.8)
            names = list(variants) if k % 2 == 0 else list(variants)[::-1]
            for v in names:
                pipeline.generate_candidates, pipeline.refine_candidates = variants[v]
                t = time.perf_counter()
                m = st.predict(img, cam)
                tm = {s: float(x) for s, x in m.inference["timings"].items()}
                tm["total"] = time.perf_counter() - t
                if k > 0:
                    rows[v].append(tm)
                    selected[v].append(len(m.objects))
            if k > 0:
                print(f"image {i} ({chairs[i]} chairs): " + ", ".join(
                    f"{v} {rows[v][-1]['total']:.2f} s ({rows[v][-1]['candidates']:.2f} s candidates)"
                    for v in variants), flush=True)
        pipeline.generate_candidates, pipeline.refine_candidates = variants["today"]
    stages = list(rows["today"][0])
    med = {v: {s: float(np.median([r[s] for r in rows[v]])) for s in stages} for v in variants}
    p95 = {v: {s: float(np.percentile([r[s] for r in rows[v]], 95)) for s in stages} for v in variants}
    new, base = variants
    print(f"\n# SeeThrough.predict, {args.n} images of {args.data} with the most chairs, "
          f"{args.threads} torch thread(s), solver {args.solver}; candidates: today vs {args.baseline}")
    print(f"| stage | {new} median | {new} p95 | {base} median | {base} p95 | speed-up (median) | speed-up (p95) |")
    print("|---|---|---|---|---|---|---|")
    for s in stages:
        print(f"| {s} | {med[new][s]:.3f} s | {p95[new][s]:.3f} s | {med[base][s]:.3f} s | {p95[base][s]:.3f} s "
              f"| {med[base][s] / max(med[new][s], 1e-9):.2f} | {p95[base][s] / max(p95[new][s], 1e-9):.2f} |")
    same = float(np.mean(np.asarray(selected[new]) == np.asarray(selected[base])))
    print(f"\nsame number of chairs selected on {same:.0%} of the images")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "data": str(args.data), "n": args.n, "baseline": args.baseline, "threads": args.threads,
            "solver": args.solver, "images": order, "median": med, "p95": p95, "per_image": rows,
            "selected": selected, "same_selected_count_fraction": same}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
