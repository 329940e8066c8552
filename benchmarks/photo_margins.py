"""Per photo: the best true-chair candidate's score against the best phantom's.

For every photo of a photo folder (``img.jpg``, ``detections.json``, optional ``cam_K.txt``),
takes the camera that ``seethrough evaluate --data PHOTOS --methods seethrough --out REPORT``
used (``REPORT/cache/seethrough/<photo>/mockup.json``: estimated rotation and eye height),
proposes candidates with the shipped pipeline, scores each by the unary ratio
``|n*m|_F / |n*n|_F`` and projects its 3D box into the image. A *true-chair* candidate has
2D IoU > 0.5 with a boxed chair; a *phantom* has IoU <= 0.1 with every boxed chair. The margin
is best true minus best phantom (positive: the scores rank a real chair first). Writes
``--json`` and a markdown table on stdout.

    seethrough evaluate --data ../shared/data/real --methods seethrough --out reports/real
    python benchmarks/photo_margins.py --report reports/real --json benchmarks/results/photo_margins.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from seethrough_pgm.evaluation.photos import iou2d, photo_items, project_boxes
from seethrough_pgm.images import read_image
from seethrough_pgm.inference.graph import unary_ratios
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.paths import shared_dir
from seethrough_pgm.pipeline import SeeThrough
from seethrough_pgm.world.mockup import SceneMockup


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="photo folder (default ../shared/data/real)")
    ap.add_argument("--report", type=Path, required=True, help="a `seethrough evaluate` report of it")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    data = a.data or (shared_dir() / "data" / "real" if shared_dir() else None)
    if data is None or not data.is_dir():
        print("no photo folder (../shared is absent; give --data)", file=sys.stderr)
        return 2
    st = SeeThrough([ObjectClass.load("chair")])
    rows = {}
    for it in photo_items(data):
        mk = a.report / "cache" / "seethrough" / it.stem / "mockup.json"
        if not mk.is_file():
            print(f"{it.stem}: not in the report ({mk}); run seethrough evaluate first", file=sys.stderr)
            return 2
        cam = SceneMockup.load(mk).camera
        img = read_image(it.image)[0]
        stage = st.propose(st.detector.heatmaps(img), cam)
        cand = stage["candidates"]["chair"]
        hm = stage["heatmaps"]["chair"]
        score = unary_ratios(cam.project(cand.keypoints_3d), hm, st._sigma(hm))
        rects, kept = project_boxes(cand.boxes, cam)
        truth = it.boxes()
        iou = np.zeros((len(cand), len(truth)))
        if kept.any() and len(truth):
            iou[kept] = iou2d(rects[kept], truth)
        best = iou.max(1) if len(truth) else np.zeros(len(cand))
        true = (best > 0.5) & kept
        phantom = (best <= 0.1) & kept
        bt = float(score[true].max()) if true.any() else None
        bp = float(score[phantom].max()) if phantom.any() else None
        rows[it.stem] = {
            "boxed": len(truth), "candidates": len(cand),
            "chairs_with_a_candidate": int((iou > 0.5).any(0).sum()) if len(truth) else 0,
            "best_true": bt, "best_phantom": bp,
            "margin": None if bt is None or bp is None else bt - bp,
            "phantoms_over_0.5": int((score[phantom] > 0.5).sum()),
        }
    print("| photo | boxed | with a candidate | best true | best phantom | margin | phantoms > 0.5 |")
    print("|---|---|---|---|---|---|---|")
    f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    for s, r in rows.items():
        print(f"| {s} | {r['boxed']} | {r['chairs_with_a_candidate']} | {f(r['best_true'])} | "
              f"{f(r['best_phantom'])} | {f(r['margin'])} | {r['phantoms_over_0.5']} |")
    m = [r["margin"] for r in rows.values() if r["margin"] is not None]
    print(f"\nmargin > 0 in {sum(v > 0 for v in m)} of {len(m)} photos with both; median {np.median(m):.3f}")
    if a.json:
        a.json.write_text(json.dumps({"data": str(data), "report": str(a.report), "photos": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
