"""Eye height estimated with the selection, on renders whose eye heights span 1.0-1.9 m.

Each image is rendered from a camera at a random eye height in ``--heights``; the pipeline gets
the same camera with its eye height replaced by the paper's 1.8 m (same intrinsics and
rotation) and ``estimate_height=True``. Reports the median relative error of the estimate
against that of keeping 1.8 m::

    python benchmarks/eye_height.py --n 40 --detector simulated \
        --out benchmarks/results/eye_height_simulated.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm


def render(i: int, seed: int, heights: tuple[float, float], size=(320, 240)):
    from seethrough_pgm.schema import Scene
    from seethrough_pgm.synth import scenes as S
    from seethrough_pgm.synth.render import render_scene

    rng = np.random.default_rng([seed, i, 7])
    scene = S.generate_scene(rng)
    cam = S.sample_camera(scene, rng, *size, eye_height=heights)
    keep = [o for o in scene.objects
            if not (cam.depth(o.box3d()).max() > 0 and cam.depth(o.box3d()).min() < 0.3)]
    scene = S.fit_room(Scene(tuple(keep), None, scene.layout, None), cam, rng)
    return render_scene(scene, cam, rng=int(seed * 100003 + i)), cam


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--heights", type=float, nargs=2, default=(1.0, 1.9))
    ap.add_argument("--assumed", type=float, default=1.8)
    ap.add_argument("--detector", choices=("simulated", "shipped"), default="simulated")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)

    from seethrough_pgm.keypoints import KeypointDetector
    from seethrough_pgm.keypoints.simulated import SimulatedDetector
    from seethrough_pgm.pipeline import SeeThrough, scaled_camera

    sim = SimulatedDetector()
    det = KeypointDetector.load_default() if a.detector == "shipped" else sim
    st = SeeThrough(detector=det)
    rows = []
    t0 = time.perf_counter()
    for i in tqdm(range(a.n), desc="eye height", unit="img"):
        res, cam = render(i, a.seed, tuple(a.heights))
        h = float(cam.center[1])
        guess = scaled_camera(cam, a.assumed / h)
        hm = sim.heatmaps(res.annotation) if a.detector == "simulated" else det.heatmaps(res.image)
        mk = st.predict_heatmaps(hm, guess, estimate_height=True)
        eh = mk.inference["eye_height"]
        n_true = sum(o.cls == "chair" for o in res.annotation.scene.objects)
        rows.append({"image": i, "true": round(h, 4), "estimate": eh["value"],
                     "source": eh["source"], "clipped": eh["clipped"],
                     "rounds": len(eh["rounds"]), "selected": len(mk.objects), "chairs": n_true,
                     "error": round(abs(eh["value"] - h) / h, 4),
                     "error_fixed": round(abs(a.assumed - h) / h, 4)})
    err = np.array([r["error"] for r in rows])
    fixed = np.array([r["error_fixed"] for r in rows])
    measured = np.array([r["source"] == "estimated" for r in rows])
    summary = {
        "command": "python benchmarks/eye_height.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "detector": a.detector, "heights": list(a.heights), "assumed": a.assumed, "n": a.n,
        "median_error_estimated": round(float(np.median(err)), 4),
        "median_error_fixed_1.8": round(float(np.median(fixed)), 4),
        "p90_error_estimated": round(float(np.percentile(err, 90)), 4),
        "share_within_10pct": round(float(np.mean(err < 0.10)), 4),
        "share_measured": round(float(measured.mean()), 4),
        "seconds": round(time.perf_counter() - t0, 1),
        "images": rows,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "images"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
