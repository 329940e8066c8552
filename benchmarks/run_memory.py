"""Peak memory of ``seethrough run`` over a folder of photos: 10 against 200 (goal: within 10%).

``run`` reads one image at a time and writes each result as it comes, so its peak resident
memory must not grow with the number of photos. This writes ``--distinct`` synthetic
JPEG photos of ``--size`` (smooth colour fields with a few dark boxes: the shipped detector
finds few keypoints on them, which keeps the candidate stage cheap; the point is memory, not
detection) and a camera JSON of that size; a folder of N photos holds them cycled (copies
under new names), so every count sees the same heaviest image and a difference in peak memory
is what accumulates, not which photo happened to need most. For each count it runs
``seethrough run FOLDER --camera CAMERA.json --out OUT`` in a fresh process and reads the
process's peak RSS (``ru_maxrss`` of the waited-for child). ``--reference REV`` also measures
``seethrough_pgm/cli/run.py`` as of a git revision (the version that decoded every image
before the first result), swapped in through a temporary copy of the package.

    python benchmarks/run_memory.py --counts 10 200 --out benchmarks/results/run_memory.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import resource, subprocess, sys, time
t = time.perf_counter()
rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
wall = time.perf_counter() - t
print(rc, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, wall)
"""


def write_photos(folder: Path, n: int, size: tuple[int, int], seed: int) -> None:
    from PIL import Image

    W, H = size
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W] / max(W, H)
    for i in range(n):
        c = rng.uniform(60, 200, (3, 3))
        img = c[0] + c[1] * xx[..., None] * 0.5 + c[2] * yy[..., None] * 0.3
        for _ in range(3):
            x0, y0 = rng.integers(0, W // 2), rng.integers(0, H // 2)
            img[y0:y0 + H // 6, x0:x0 + W // 8] *= 0.4
        Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(folder / f"photo{i:04d}.jpg",
                                                                    quality=90)


def measure(cmd: list[str], env: dict, cwd: Path) -> dict:
    # cwd matters: ``python -m`` puts it first on sys.path, ahead of PYTHONPATH
    out = subprocess.run([sys.executable, "-c", _CHILD, *cmd], env=env, capture_output=True,
                         text=True, check=True, cwd=cwd).stdout.split()
    rc, kb, wall = int(out[0]), int(out[1]), float(out[2])
    return {"exit_code": rc, "peak_rss_mb": round(kb / 1024, 1), "wall_s": round(wall, 1)}


def reference_tree(rev: str, tmp: Path) -> Path:
    """A copy of the package with ``cli/run.py`` (and what it needs) as of ``rev``."""
    tree = tmp / "reference"
    for pkg in ("seethrough_pgm", "solvers", "factors"):
        shutil.copytree(ROOT / pkg, tree / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    old = subprocess.run(["git", "show", f"{rev}:seethrough_pgm/cli/run.py"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    (tree / "seethrough_pgm" / "cli" / "run.py").write_text(old)
    return tree


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[10, 200])
    ap.add_argument("--size", default="1280x960", help="photo size WxH (default 1280x960, 1.2 Mpx)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--distinct", type=int, default=10, help="distinct photos, cycled (default 10)")
    ap.add_argument("--reference", metavar="REV", help="also measure cli/run.py as of this git revision")
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args(argv)

    from seethrough_pgm.camera import Camera

    W, H = (int(v) for v in args.size.lower().split("x"))
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        photos = tmp / "photos"
        photos.mkdir()
        t = time.perf_counter()
        write_photos(photos, args.distinct, (W, H), args.seed)
        distinct = sorted(photos.iterdir())
        print(f"wrote {args.distinct} photos {W}x{H} in {time.perf_counter() - t:.1f} s", flush=True)
        cam = tmp / "camera.json"
        cam.write_text(json.dumps(Camera.look(pitch_deg=15, width=W, height=H).to_dict()))
        versions = [("current", ROOT)]
        if args.reference:
            versions.append((f"reference {args.reference}", reference_tree(args.reference, tmp)))
        for name, tree in versions:
            for n in args.counts:
                folder = tmp / f"in{n}"
                folder.mkdir(exist_ok=True)
                for i in range(n):
                    dst = folder / f"photo{i:04d}.jpg"
                    if not dst.exists():
                        shutil.copyfile(distinct[i % len(distinct)], dst)
                out = tmp / f"out-{len(rows)}"
                cmd = [sys.executable, "-m", "seethrough_pgm.cli", "run", str(folder),
                       "--camera", str(cam), "--out", str(out)]
                r = measure(cmd, dict(env, PYTHONPATH=str(tree)), cwd=tree)
                done = sum((d / "mockup.json").is_file() for d in out.iterdir()) if out.is_dir() else 0
                row = {"version": name, "photos": n, "results": done, **r}
                rows.append(row)
                print(json.dumps(row), flush=True)
                shutil.rmtree(out, ignore_errors=True)
    by = {(r["version"], r["photos"]): r["peak_rss_mb"] for r in rows}
    lo, hi = min(args.counts), max(args.counts)
    ratio = by[("current", hi)] / by[("current", lo)]
    summary = {"peak_rss_ratio": round(ratio, 3), "within_10_percent": bool(ratio <= 1.10)}
    if args.reference:
        ref = f"reference {args.reference}"
        summary["reference_peak_rss_ratio"] = round(by[(ref, hi)] / by[(ref, lo)], 3)
    print(f"peak RSS {hi} vs {lo} photos: {ratio:.3f}x", flush=True)
    if args.out:
        doc = {"command": "python benchmarks/run_memory.py " + " ".join(argv or sys.argv[1:]),
               "photo_size": [W, H], "distinct_photos": args.distinct, "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
               "rows": rows, **summary}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
