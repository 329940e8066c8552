"""Today's hybrid against a reference revision's on dumped selection graphs, in one run.

    python benchmarks/solver_scenes.py --graphs DIR --out benchmarks/results/solver_study_round3/scenes.json

``DIR`` holds ``IMAGE/roundK.uai`` as ``seethrough run --dump-graphs DIR`` writes them
(``benchmarks/scene_graphs.py``). Each graph is solved by today's ``hybrid`` and the
reference's (``solvers`` and ``factors`` of ``--reference`` unpacked by ``git archive``), each
in its own process after its imports, alternating so both see the same load; ``--repeats``
times. Rows: energy, status, median wall and CPU seconds (the solve only), and the methods of
today's components.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import solvers
import ortools.sat.python.cp_model, scipy.optimize  # back-ends imported outside the solve
from factors import uai
g = uai.read_uai(sys.argv[1]).compile()
c0 = time.process_time()
r = solvers.solve(g, "hybrid", time_limit=float(sys.argv[2]))
print(json.dumps({"energy": r.energy, "status": r.status.value, "wall": r.wall_time,
                  "cpu": time.process_time() - c0, "methods": r.info.get("methods", {}),
                  "largest_component": r.info.get("largest_component")}))
"""


def solve(path: Path, code: str, limit: float) -> dict:
    env = dict(os.environ, PYTHONPATH=code)
    p = subprocess.run([sys.executable, "-c", CHILD, str(path), str(limit)], capture_output=True,
                       text=True, env=env, cwd=code, timeout=600)
    if p.returncode:
        return {"error": p.stderr[-400:]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--graphs", type=Path, required=True)
    ap.add_argument("--reference", default="1f2961f")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    ref = tempfile.mkdtemp(prefix="reference_")
    subprocess.run(f"git -C {ROOT} archive {a.reference} solvers factors | tar -x -C {ref}",
                   shell=True, check=True)
    rows = []
    for path in sorted(a.graphs.glob("*/round*.uai")):
        runs: dict = {"today": [], a.reference: []}
        for _ in range(a.repeats):
            runs["today"].append(solve(path, str(ROOT), a.time_limit))
            runs[a.reference].append(solve(path, ref, a.time_limit))
        row = {"graph": f"{path.parent.name}/{path.stem}", "runs": runs}
        for k, rs in runs.items():
            ok = [r for r in rs if "error" not in r]
            if ok:
                row[k] = {"energy": ok[0]["energy"], "status": ok[0]["status"],
                          "wall": statistics.median(r["wall"] for r in ok),
                          "cpu": statistics.median(r["cpu"] for r in ok),
                          "methods": ok[0]["methods"]}
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "runs"}), flush=True)
    lines = [f"| graph | status | energy | today wall s | today cpu s | {a.reference} wall s | "
             f"{a.reference} cpu s | cpu ratio | today's methods |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t, f = r.get("today"), r.get(a.reference)
        if not t or not f:
            lines.append(f"| {r['graph']} | error | | | | | | | |")
            continue
        same = abs(t["energy"] - f["energy"]) <= 1e-6 * (1 + abs(f["energy"]))
        lines.append(
            f"| {r['graph']} | {t['status']}{'' if same else ' (energy differs)'} | {t['energy']:.4f} | "
            f"{t['wall']:.3f} | {t['cpu']:.3f} | {f['wall']:.3f} | {f['cpu']:.3f} | "
            f"{f['cpu'] / max(t['cpu'], 1e-9):.2f}x | {t['methods']} |")
    tot_t = sum(r["today"]["cpu"] for r in rows if r.get("today") and r.get(a.reference))
    tot_f = sum(r[a.reference]["cpu"] for r in rows if r.get("today") and r.get(a.reference))
    lines.append(f"\nTotal CPU s: today {tot_t:.2f}, {a.reference} {tot_f:.2f} ({tot_f / max(tot_t, 1e-9):.2f}x).")
    text = "\n".join(lines)
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(rows, indent=1))
        a.out.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
