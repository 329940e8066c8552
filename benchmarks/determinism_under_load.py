"""Same input, same mockup: `seethrough run` alone and beside CPU-saturating processes.

Renders ``seethrough synth --n N --seed S --split test`` images, runs ``seethrough run`` on each
with its ground-truth camera, once on the machine as it is and once beside ``--load`` busy
processes, and compares the two ``mockup.json`` files with its timings removed (every
``inference.rounds[*].time_*`` key and the stage timings ``inference.timings``: the only keys
allowed to differ). Writes a JSON summary::

    python benchmarks/determinism_under_load.py --out benchmarks/results/determinism_under_load.json

Exit code 1 when any mockup differs.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _spin() -> None:  # pragma: no cover - runs in the load processes
    while True:
        pass


def comparable(mockup: dict) -> dict:
    """The mockup without its timings: the rounds' ``time_*`` keys and the stage timings
    block ``inference.timings`` (seconds per stage)."""
    m = json.loads(json.dumps(mockup))
    m.get("inference", {}).pop("timings", None)
    for r in m.get("inference", {}).get("rounds", []):
        for k in [k for k in r if k.startswith("time_")]:
            del r[k]
    return m


def differences(a, b, path="") -> list[str]:
    """Paths (``inference.rounds[0].energy``) where two JSON values differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += differences(a.get(k), b.get(k), f"{path}.{k}" if path else k)
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        out = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            out += differences(x, y, f"{path}[{i}]")
        return out
    return [] if a == b else [path]


def run_all(images: list[Path], cams: dict, out: Path, extra: list[str]) -> dict:
    """Each image twice: with its camera file, and with only its intrinsics (rotation from
    the image, eye height estimated with the selection)."""
    res = {}
    for img in images:
        for mode in ("camera", "intrinsics"):
            o = out / mode / img.stem
            cam = ["--camera", str(cams[img.stem])] if mode == "camera" else \
                ["--intrinsics", str(cams[img.stem]).replace(".camera.json", ".K.txt")]
            t0 = time.perf_counter()
            subprocess.run(
                [sys.executable, "-m", "seethrough_pgm.cli", "run", str(img), *cam, "--out",
                 str(o), *extra],
                check=True, capture_output=True, text=True,
            )
            res[f"{img.stem} {mode}"] = (json.loads((o / "mockup.json").read_text()),
                                         time.perf_counter() - t0)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--load", type=int, default=3, help="busy processes beside the second run")
    ap.add_argument("--solver", default=None, help="--solver passed to run (default: the config's)")
    ap.add_argument("--out", type=Path, required=True, help="summary JSON")
    a = ap.parse_args(argv)
    extra = ["--solver", a.solver] if a.solver else []
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        subprocess.run(
            [sys.executable, "-m", "seethrough_pgm.cli", "synth", "--n", str(a.n), "--seed",
             str(a.seed), "--split", "test", "--out", str(td / "data")],
            check=True, capture_output=True,
        )
        images = sorted((td / "data" / "images").glob("*.png"))
        cams = {}
        for img in images:
            ann = json.loads((td / "data" / "annotations" / f"{img.stem}.json").read_text())
            cams[img.stem] = td / f"{img.stem}.camera.json"
            cams[img.stem].write_text(json.dumps(ann["camera"]))
            (td / f"{img.stem}.K.txt").write_text(
                "\n".join(" ".join(repr(float(v)) for v in row) for row in ann["camera"]["K"]) + "\n")
        quiet = run_all(images, cams, td / "quiet", extra)
        procs = [mp.Process(target=_spin, daemon=True) for _ in range(a.load)]
        for p in procs:
            p.start()
        try:
            loaded = run_all(images, cams, td / "loaded", extra)
        finally:
            for p in procs:
                p.terminate()
                p.join()
    rows, same_all = [], True
    for stem in sorted(quiet):
        mq, tq = quiet[stem]
        ml, tl = loaded[stem]
        diff = differences(comparable(mq), comparable(ml))
        same = not diff
        same_all &= same
        rows.append({
            "image": stem, "same": same,
            "eye_height": mq["inference"].get("eye_height"), "differences": diff[:20], "objects": len(mq["objects"]),
            "rounds": [{k: r[k] for k in ("iteration", "status", "stop_reason", "energy", "selected")
                        if k in r} for r in mq["inference"]["rounds"]],
            "seconds_quiet": round(tq, 2), "seconds_loaded": round(tl, 2),
        })
    summary = {
        "command": "python benchmarks/determinism_under_load.py " + " ".join(argv or sys.argv[1:]),
        "data": f"seethrough synth --n {a.n} --seed {a.seed} --split test",
        "solver": a.solver or "config default", "load_processes": a.load,
        "all_same": same_all, "images": rows,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "images"}))
    for r in rows:
        print(r["image"], "same" if r["same"] else "DIFFERENT", r["objects"], "objects",
              [x["status"] for x in r["rounds"]], f'{r["seconds_quiet"]} s / {r["seconds_loaded"]} s',
              *r["differences"][:5])
    return 0 if same_all else 1


if __name__ == "__main__":
    sys.exit(main())
