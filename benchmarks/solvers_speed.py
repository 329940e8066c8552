"""Solver speed and quality on the chair-selection-shaped family, with pgmpy as the reference.

    python benchmarks/solvers_speed.py                       # N = 20, 100, 300, 1000, 3000
    python benchmarks/solvers_speed.py --quick               # N = 20, 100, short limits
    python benchmarks/solvers_speed.py --sizes 100 1000 --solvers cpsat milp icm

Instances: ``solvers.families.chairs(N, seed)`` (N candidates uniform in a square of side
sqrt(N) m, keep cost Normal(0, 2), both-kept costs Uniform(5, 20) closer than 0.4 m and
Uniform(-3, 3) within 1.5 m: non-submodular). Every (solver, N) runs in its own process with a
time limit and a memory limit (``resource.RLIMIT_AS``), so a solver that blows up cannot take
the machine with it; pgmpy's exact MAP (variable elimination, which builds the joint table)
is the reference column where it finishes. The table reports wall time (s, including model
building) and energy per solver, the best energy per size and each solver's gap to it; the
``ratio`` line gives each solver's time relative to the reference solver (``--reference``,
default cpsat) measured in the same run. ``--out`` writes all records as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SIZES = (20, 100, 300, 1000, 3000)


def _limit_memory(mb: int):
    def fn():
        lim = mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
        os.nice(5)

    return fn


def child(solver: str, n: int, seed: int, time_limit: float, hard: bool) -> dict:
    """One run, in this (child) process; returns the record."""
    import warnings

    warnings.filterwarnings("ignore")
    import numpy as np

    import solvers
    from solvers.families import chairs

    g = chairs(n, seed, hard_duplicates=hard)
    if solver == "pgmpy":
        from pgmpy.inference import VariableElimination

        import factors

        t0 = time.perf_counter()
        model = factors.to_pgmpy(g)
        mp = VariableElimination(model).map_query(show_progress=False)
        x = factors.labels_from_pgmpy(g, mp)
        return {
            "energy": float(g.energy(x)),
            "status": "EXACT",
            "time": time.perf_counter() - t0,
            "bound": None,
        }
    cls = solvers.get(solver)
    params = {"time_limit": time_limit} if "time_limit" in cls.param_names() else {}
    # warm-up on a 3-variable instance so back-end imports are not timed
    cls(**params).solve(chairs(3, 0))
    import ortools.sat.python.cp_model  # noqa: F401  (feasibility repair uses it)

    t0 = time.perf_counter()
    try:
        r = cls(**params).solve(g)
    except solvers.UnsupportedGraph as exc:  # the solver's documented refusal
        return {"energy": None, "status": "UNSUPPORTED", "time": time.perf_counter() - t0,
                "bound": None, "error": str(exc)[:200]}
    dt = time.perf_counter() - t0
    e = float(r.energy)
    return {
        "energy": e if np.isfinite(e) else None,
        "status": r.status.value,
        "time": dt,
        "bound": None if r.bound is None else float(r.bound),
    }


def run_one(solver, n, seed, time_limit, hard, mem_mb, grace=30.0) -> dict:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        solver,
        str(n),
        str(seed),
        str(time_limit),
        "1" if hard else "0",
    ]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    try:
        p = subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            timeout=time_limit + grace,
            preexec_fn=_limit_memory(mem_mb),
            env=env,
        )
    except subprocess.TimeoutExpired:
        return {
            "solver": solver,
            "n": n,
            "status": "TIMEOUT",
            "time": time.perf_counter() - t0,
            "energy": None,
            "bound": None,
        }
    if p.returncode != 0:
        err = (p.stderr.strip().splitlines() or ["?"])[-1]
        status = "OOM" if "MemoryError" in p.stderr or p.returncode < 0 else "ERROR"
        return {
            "solver": solver,
            "n": n,
            "status": status,
            "error": err[:200],
            "time": time.perf_counter() - t0,
            "energy": None,
            "bound": None,
        }
    rec = json.loads(p.stdout.strip().splitlines()[-1])
    rec.update(solver=solver, n=n)
    return rec


def build_speed(n_factors: int = 100_000) -> float:
    """Seconds to build and compile 10^5 pairwise factors through the batched path."""
    import numpy as np

    import factors

    rng = np.random.default_rng(0)
    n = n_factors // 4
    edges = rng.integers(0, n, (n_factors, 2))
    edges[:, 1] = np.where(edges[:, 0] == edges[:, 1], (edges[:, 1] + 1) % n, edges[:, 1])
    tables = rng.normal(size=(n_factors, 2, 2))
    t0 = time.perf_counter()
    g = factors.FactorGraph()
    v = g.add_variables(n)
    g.add_unaries(v, rng.normal(size=(n, 2)))
    g.add_pairwise(edges, tables)
    g.compile()
    return time.perf_counter() - t0


def table(records, sizes, names) -> str:
    by = {(r["solver"], r["n"]): r for r in records}
    best = {}
    for n in sizes:
        es = [
            by[(s, n)]["energy"] for s in names if (s, n) in by and by[(s, n)]["energy"] is not None
        ]
        best[n] = min(es) if es else None
    lines = []
    head = "| solver | " + " | ".join(f"N={n} time [s] | N={n} energy" for n in sizes) + " |"
    lines.append(head)
    lines.append("|" + "---|" * (1 + 2 * len(sizes)))
    for s in names:
        cells = []
        for n in sizes:
            r = by.get((s, n))
            if r is None:
                cells += ["-", "-"]
                continue
            t = f"{r['time']:.2f}"
            if r["energy"] is None:
                cells += [t, r["status"]]
            else:
                gap = r["energy"] - best[n]
                mark = "*" if r["status"] in ("OPTIMAL", "EXACT") else ""
                cells += [t, f"{r['energy']:.3f}{mark}" + (f" (+{gap:.3f})" if gap > 1e-6 else "")]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="N = 20, 100 and short limits")
    ap.add_argument("--sizes", type=int, nargs="+", default=None)
    ap.add_argument("--solvers", nargs="+", default=None, help="default: every available solver")
    ap.add_argument("--reference", default="cpsat", help="time ratios are relative to this solver")
    ap.add_argument("--time-limit", type=float, default=60.0, help="per run, seconds")
    ap.add_argument("--pgmpy-time-limit", type=float, default=60.0)
    ap.add_argument("--memory-mb", type=int, default=4096, help="per-run address-space limit")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hard-duplicates", action="store_true", help="duplicates as exclusions")
    ap.add_argument("--no-pgmpy", action="store_true")
    ap.add_argument("--out", type=Path, default=None, help="write records as JSON")
    args = ap.parse_args(argv)
    if args.child:
        s, n, seed, tl, hard = args.child
        print(json.dumps(child(s, int(n), int(seed), float(tl), hard == "1")))
        return 0

    from tqdm import tqdm

    import solvers

    sizes = args.sizes or ([20, 100] if args.quick else list(DEFAULT_SIZES))
    tl = 5.0 if args.quick else args.time_limit
    names = args.solvers or [s for s in solvers.available() if s != "pgmpy_mplp"]
    jobs = []
    for n in sizes:
        for s in names:
            cls = solvers.get(s)
            if s == "bruteforce" and n > 20:
                continue
            if cls.binary_only is False and s == "bruteforce" and n > 22:
                continue
            jobs.append((s, n))
        if not args.no_pgmpy and n <= 100:
            jobs.append(("pgmpy", n))
    t_build = build_speed()
    records = []
    for s, n in tqdm(jobs, desc="runs", unit="run", mininterval=2.0, file=sys.stderr):
        lim = args.pgmpy_time_limit if s == "pgmpy" else tl
        records.append(run_one(s, n, args.seed, lim, args.hard_duplicates, args.memory_mb))
    cols = names + (["pgmpy"] if not args.no_pgmpy else [])
    print(
        f"chairs family (seed {args.seed}{', hard duplicates' if args.hard_duplicates else ''}), "
        f"time limit {tl:g} s per run, memory limit {args.memory_mb} MB; * = proven optimal"
    )
    print(table(records, sizes, cols))
    ref = {r["n"]: r["time"] for r in records if r["solver"] == args.reference}
    ratios = []
    for s in cols:
        rs = [
            f"N={r['n']}: {r['time'] / ref[r['n']]:.2f}"
            for r in records
            if r["solver"] == s and r["n"] in ref and ref[r["n"]] > 0 and r["energy"] is not None
        ]
        if rs:
            ratios.append(f"  {s}: " + ", ".join(rs))
    print(f"time ratio to {args.reference} (same run; finished runs only):")
    print("\n".join(ratios))
    print(f"factor graph build + compile of 10^5 pairwise factors: {t_build:.3f} s")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            json.dumps(
                {"records": records, "build_1e5_s": t_build, "sizes": sizes, "time_limit": tl},
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
