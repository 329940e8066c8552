"""Issue 19's targets in one run: surface labelling, pedigree, chairs; ratios against anchors
measured beside them.

    python benchmarks/solver_round3.py --out benchmarks/results/solver_study_round3/targets.json

Every run is its own process (imports, back-ends included, and the compile timed apart
from the solve: ``import_s``, ``build_s``; the instances are built once here by the current
``solvers.families`` and handed over pickled, so round two's code solves the same graphs), one
after another, so all share the machine's load of the moment. Rows:

- ``surface`` (``solvers.families.surface_labelling``, 300 superpixels, 7 labels, third-order):
  ``hybrid`` (time to proof, time to a labeling within 1 % of the optimum), HiGHS (``milp``),
  round two's ``hybrid`` (10 s limit), ``icm`` and the unary argmin (energy over the optimum);
- ``pedigree`` (``solvers.families.pedigree``, 1000 individuals, 3 states, zeros): ``hybrid``,
  ``hybrid:dual=false`` (no SRMP phase; low-degree elimination kept), round two's ``hybrid``
  and ``cpsat``;
- ``chairs`` N=1000 and 3000 (``solvers.families.chairs``): ``hybrid`` now and round two's
  ``hybrid`` (the solvers of commit 8587431, unpacked by ``git archive`` into a temporary
  directory), 3 repeats each (median).

Every family also runs ``hybrid@REF`` (``--reference``, default 1f2961f: round three before
the speed work) right after today's ``hybrid``, so the two share the load. ``cpu_s`` is the
solving process's CPU time (``time.process_time``, the solve only; HiGHS' ``milp`` runs in a
child process, so its CPU time is not counted there). ``--only`` picks families, and
``--no-anchors`` keeps only today's and the reference's hybrid.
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
ROUND_TWO = "8587431"
REFERENCE = "1f2961f"  # round three before this session's speed work

CHILD = r"""
import json, sys, time
import numpy as np
spec = json.loads(sys.argv[1])
t0 = time.perf_counter()
c0 = time.process_time()
import solvers
import ortools.sat.python.cp_model, scipy.optimize  # back-ends imported outside the solve
t1 = time.perf_counter()
import pickle
with open(spec["pickle"], "rb") as fh:  # built by the current families (round two lacks them)
    g = pickle.load(fh).compile()
t2 = time.perf_counter()
c2 = time.process_time()
if spec["solver"] == "unary":
    x = g.unary_argmin(); print(json.dumps({"energy": float(g.energy(x)), "wall": 0.0, "status": "FEASIBLE", "bound": None, "trace": []})); sys.exit()
r = solvers.solve(g, spec["solver"], **spec["params"])
cpu = time.process_time() - c2
tr = [[p.time, p.energy, p.bound] for p in r.trace]
print(json.dumps({"energy": r.energy, "bound": r.bound, "status": r.status.value, "wall": r.wall_time, "cpu_s": cpu,
                  "import_s": t1 - t0, "build_s": t2 - t1, "solvers_from": solvers.__file__,
                  "trace": tr, "info": {k: v for k, v in r.info.items() if isinstance(v, (int, float, str))}}))
"""


def run(spec: dict, pythonpath: str) -> dict:
    # the child starts in the code's own folder: ``python -c`` puts the working directory
    # first on sys.path, so running from the checkout would import the checkout's solvers
    env = dict(os.environ, PYTHONPATH=pythonpath)
    p = subprocess.run([sys.executable, "-c", CHILD, json.dumps(spec)], capture_output=True,
                       text=True, env=env, timeout=600, cwd=pythonpath)
    if p.returncode:
        return {**spec, "error": p.stderr[-500:]}
    return {**spec, **json.loads(p.stdout.strip().splitlines()[-1])}


def time_to(rec: dict, target: float) -> float | None:
    for t, e, _ in rec.get("trace", []):
        if e is not None and e <= target:
            return t
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--reference", default=REFERENCE,
                    help="a revision whose hybrid runs beside today's on every row (hybrid@REV)")
    ap.add_argument("--only", nargs="+", choices=["surface", "pedigree", "chairs"],
                    default=["surface", "pedigree", "chairs"])
    ap.add_argument("--anchors", action=argparse.BooleanOptionalAction, default=True,
                    help="HiGHS, CP-SAT, round two, ICM and the unary argmin rows")
    ap.add_argument("--quick", action="store_true", help="smaller instances, for a smoke run")
    a = ap.parse_args(argv)
    here = str(ROOT)
    tmp = tempfile.mkdtemp(prefix="round2_")
    subprocess.run(f"git -C {ROOT} archive {ROUND_TWO} solvers factors | tar -x -C {tmp}",
                   shell=True, check=True)
    ref = tempfile.mkdtemp(prefix="reference_")
    subprocess.run(f"git -C {ROOT} archive {a.reference} solvers factors | tar -x -C {ref}",
                   shell=True, check=True)
    rv = f"hybrid@{a.reference}"
    S, P, C = (60, 200, (300, 1000)) if a.quick else (300, 1000, (1000, 3000))
    recs = []

    import pickle

    sys.path.insert(0, here)
    from solvers import families

    built: dict = {}

    def go(spec, path=here):
        key = (spec["family"], spec["size"], spec["seed"])
        if key not in built:
            f = os.path.join(tmp, "inst_{}_{}_{}.pkl".format(*key))
            with open(f, "wb") as fh:
                pickle.dump(families.make(*key), fh)
            built[key] = f
        spec = {**spec, "pickle": built[key]}
        r = run(spec, path)
        recs.append(r)
        print(json.dumps({k: v for k, v in r.items() if k not in ("trace", "pickle")})[:300], flush=True)
        return r

    # today's hybrid and the reference's alternate, so both see the same load
    for seed in a.seeds if "surface" in a.only else []:
        base = {"family": "surface", "size": S, "seed": seed}
        go({**base, "solver": "hybrid", "params": {"time_limit": 30}, "variant": "hybrid"})
        go({**base, "solver": "hybrid", "params": {"time_limit": 30}, "variant": rv}, ref)
        if a.anchors:
            go({**base, "solver": "milp", "params": {"time_limit": 60}, "variant": "milp"})
            go({**base, "solver": "hybrid", "params": {"time_limit": 10}, "variant": f"hybrid@{ROUND_TWO}"}, tmp)
            go({**base, "solver": "icm", "params": {}, "variant": "icm"})
            go({**base, "solver": "unary", "params": {}, "variant": "unary argmin"})
    for seed in a.seeds if "pedigree" in a.only else []:
        base = {"family": "pedigree", "size": P, "seed": seed}
        go({**base, "solver": "hybrid", "params": {"time_limit": 30}, "variant": "hybrid"})
        go({**base, "solver": "hybrid", "params": {"time_limit": 30}, "variant": rv}, ref)
        if a.anchors:
            go({**base, "solver": "hybrid", "params": {"time_limit": 30, "dual": False},
                "variant": "hybrid:dual=false"})
            go({**base, "solver": "hybrid", "params": {"time_limit": 30}, "variant": f"hybrid@{ROUND_TWO}"}, tmp)
            go({**base, "solver": "cpsat", "params": {"time_limit": 30}, "variant": "cpsat"})
    for n in C if "chairs" in a.only else []:
        for rep in range(3):
            base = {"family": "chairs", "size": n, "seed": 0, "solver": "hybrid", "params": {},
                    "repeat": rep}
            go({**base, "variant": "hybrid"})
            go({**base, "variant": rv}, ref)
            if a.anchors:
                go({**base, "variant": f"hybrid@{ROUND_TWO}"}, tmp)
    # summary
    lines = ["| family | size | seed | variant | status | energy | bound | wall s | cpu s | to 1 % s | ratio |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    keyed: dict = {}
    for r in recs:
        keyed.setdefault((r["family"], r["size"], r["seed"]), []).append(r)
    for (fam, size, seed), rs in keyed.items():
        proven = [r["energy"] for r in rs if r.get("status") == "OPTIMAL"]
        opt = min(proven) if proven else min(r.get("energy", float("inf")) for r in rs)
        ref = next((r for r in rs if r["variant"] == "hybrid"), None)
        by = {}
        for r in rs:
            by.setdefault(r["variant"], []).append(r)
        for v, rr in by.items():
            wall = statistics.median(r.get("wall", float("nan")) for r in rr)
            cpu = statistics.median(r.get("cpu_s", float("nan")) for r in rr)
            r0 = rr[0]
            ts = [time_to(r, opt * 1.01 if opt > 0 else opt + 0.01 * abs(opt)) for r in rr]
            t1 = statistics.median(ts) if all(t is not None for t in ts) else None
            ratio = ""
            if ref is not None and v != "hybrid" and r0.get("wall"):
                rw = statistics.median(r["wall"] for r in by["hybrid"])
                ratio = f"{wall / rw:.2f}x hybrid" if rw else ""
            if v == "unary argmin" or v == "icm":
                ratio = f"energy {r0['energy'] / opt:.3f}x optimum"
            lines.append(
                f"| {fam} | {size} | {seed} | {v} | {r0.get('status')} | {r0.get('energy', float('nan')):.4f} | "
                f"{'' if r0.get('bound') is None else format(r0['bound'], '.4f')} | {wall:.3f} | {cpu:.3f} | "
                f"{'' if t1 is None else format(t1, '.3f')} | {ratio} |"
            )
    text = "\n".join(lines)
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(recs, indent=1))
        a.out.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
