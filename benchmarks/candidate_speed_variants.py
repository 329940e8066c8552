"""The candidate stage alone, CPU time per image: an older tree's against today's defaults and
opt-in variants, interleaved in one process.

For the ``--n`` test images with the most chairs (as ``benchmarks/pipeline_timing.py --data``
picks them) it runs the shipped detector once per image, then ``generate_candidates`` with the
candidate package of ``--baseline-tree`` (imported under another name; the record type is
today's) and with today's package under the default config and each ``--variant NAME=JSON``
(``CandidateConfig`` fields over the shipped config's), the order rotating from image to image.
CPU time (``time.process_time``), not wall time: on a shared machine wall time counts the
waits for a core. Prints per-variant medians, p95s and sums, their ratios to the baseline, and
whether the default's candidates equal the baseline's (same count, poses within 1e-6).

    python benchmarks/candidate_speed_variants.py --data data/test --n 20 --baseline-tree ../ref \\
        --variant 'prune={"lm_prune_iter": 5}'
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def load_tree(tree: Path, where: Path):
    """``seethrough_pgm/candidates`` of ``tree`` as the module ``_candidates_base``."""
    name = "_candidates_base"
    d = where / name
    d.mkdir(parents=True)
    for f in (tree / "seethrough_pgm" / "candidates").glob("*.py"):
        src = f.read_text().replace("seethrough_pgm.candidates.record", "@RECORD@")
        src = src.replace("seethrough_pgm.candidates.", name + ".").replace(
            "seethrough_pgm.candidates import", name + " import")
        (d / f.name).write_text(src.replace("@RECORD@", "seethrough_pgm.candidates.record"))
    sys.path.insert(0, str(where))
    return importlib.import_module(name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--baseline-tree", type=Path, required=True)
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=JSON")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    import seethrough_pgm.candidates as today
    from seethrough_pgm.config import InferenceConfig
    from seethrough_pgm.keypoints import KeypointDetector
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.pipeline import SeeThrough
    from seethrough_pgm.synth.dataset import SynthDataset
    from seethrough_pgm.world.camera import Camera

    tmp = Path(tempfile.mkdtemp())
    try:
        old = load_tree(args.baseline_tree.resolve(), tmp)
        chair = ObjectClass.load("chair")
        st = SeeThrough([chair], detector=KeypointDetector.load_default(), config=InferenceConfig())
        cfg = st.candidate_config
        cfg_old = old.CandidateConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(old.CandidateConfig)})
        runs = {"baseline": (old.generate_candidates, cfg_old), "today": (today.generate_candidates, cfg)}
        for v in args.variant:
            name, js = v.split("=", 1)
            runs[name] = (today.generate_candidates, dataclasses.replace(cfg, **json.loads(js)))
        ds = SynthDataset(args.data)
        anns = [ds.annotation(i) for i in range(len(ds))]
        chairs = [sum(o.cls == "chair" for o in a.scene.objects) for a in anns]
        order = sorted(range(len(ds)), key=lambda i: (-chairs[i], i))[: args.n]
        names = list(runs)
        cpu = {n: [] for n in names}
        same = []
        for k, i in enumerate(order):
            c0 = anns[i].camera
            a = c0.angles()
            cam = Camera.from_intrinsics(c0.K, c0.width, c0.height, pitch_deg=a["pitch_deg"], height_m=1.8)
            hm = st._channels(st.detector.heatmaps(ds.image(i)), chair)
            pk = st._peaks(hm)
            out = {}
            for n in names[k % len(names):] + names[: k % len(names)]:
                fn, c = runs[n]
                t = time.process_time()
                out[n] = fn(chair, cam, pk, hm, c)
                cpu[n].append(time.process_time() - t)
            b, t_ = out["baseline"], out["today"]
            same.append(len(b) == len(t_) and bool(np.allclose(b.poses, t_.poses, atol=1e-6)))
            print(f"image {i} ({chairs[i]} chairs): " + ", ".join(f"{n} {cpu[n][-1]:.2f} s" for n in names),
                  flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"\n# candidate stage, CPU seconds, the {args.n} images of {args.data} with the most chairs")
    print("| variant | median | p95 | sum | speed-up vs baseline (sum) | (median) | (p95) |")
    print("|---|---|---|---|---|---|---|")
    stats = {}
    for n in names:
        x = np.asarray(cpu[n])
        stats[n] = {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "sum": float(x.sum())}
    for n in names:
        s, b = stats[n], stats["baseline"]
        print(f"| {n} | {s['median']:.3f} | {s['p95']:.3f} | {s['sum']:.2f} | {b['sum'] / s['sum']:.2f} "
              f"| {b['median'] / s['median']:.2f} | {b['p95'] / s['p95']:.2f} |")
    print(f"\ntoday's default candidates equal the baseline's (count, poses within 1e-6) on "
          f"{sum(same)} of {len(same)} images")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"images": order, "variants": {n: dataclasses.asdict(runs[n][1])
                                                                         for n in names if n != "baseline"},
                                         "cpu": cpu, "stats": stats, "same_as_baseline": same}, indent=1,
                                        default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
