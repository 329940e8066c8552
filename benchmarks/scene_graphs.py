"""Selection problems from real runs, for solver studies: dump the factor graphs of N test images.

Runs ``seethrough run IMAGE --camera CAMERA --dump-graphs OUT/graphs`` on the first ``--n``
images of a dataset (each with its annotation's camera), then, with ``--solvers``, the solver
study on them::

    python benchmarks/scene_graphs.py --data data/test --n 50 --out scratch/scenes \
        --solvers hybrid cpsat milp toulbar2 icm tabu --time-limit 10 \
        --summary benchmarks/results/scene_graphs_study.md
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--solvers", nargs="*", default=[])
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--summary", type=Path, help="copy the study's summary.md here")
    a = ap.parse_args(argv)
    cli = [sys.executable, "-m", "seethrough_pgm.cli"]
    images = sorted((a.data / "images").glob("*.png"))[: a.n]
    graphs = a.out / "graphs"
    for img in images:
        if (graphs / img.stem).is_dir() and any((graphs / img.stem).glob("*.uai")):
            continue  # resumable
        ann = json.loads((a.data / "annotations" / f"{img.stem}.json").read_text())
        cam = a.out / "cameras" / f"{img.stem}.json"
        cam.parent.mkdir(parents=True, exist_ok=True)
        cam.write_text(json.dumps(ann["camera"]))
        subprocess.run([*cli, "run", str(img), "--camera", str(cam), "--dump-graphs", str(graphs),
                        "--out", str(a.out / "mockups" / img.stem)], check=True,
                       stdout=subprocess.DEVNULL)
        print(img.stem, len(list((graphs / img.stem).glob("*.uai"))), "graphs", flush=True)
    if a.solvers:
        study = a.out / "study"
        subprocess.run([*cli, "bench-solvers", "--family", f"scenes:{graphs}", "--solvers",
                        *a.solvers, "--time-limit", str(a.time_limit), "--workers",
                        str(a.workers), "--out", str(study)], check=True)
        if a.summary:
            a.summary.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(study / "summary.md", a.summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
