"""Every registered solver on the 800-variable, 7-label third-order instance with a 1 s limit.

Issue 15: ``time_limit`` bounds the wall time of ``solve()`` from entry to return, so every
solver's ``wall_time`` (and the time measured around the call) must be <= limit + 0.5 s.
Solvers that refuse the graph (``UnsupportedGraph``) must refuse within the same bound; the
pairwise-only ones (which refuse it) are then also timed on the same family's pairwise
instance (no triples, degree 4), so every solver is timed on a model it takes.

    python benchmarks/solvers_time_limit.py [--limit 1.0] [--n 800] [--states 7] [--seed 0]
        [--out benchmarks/results/solvers_time_limit.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import solvers  # noqa: E402
from solvers.families import third_order  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--limit", type=float, default=1.0)
    ap.add_argument("--n", type=int, default=800)
    ap.add_argument("--states", type=int, default=7)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solvers", nargs="*", default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    g = third_order(a.n, a.seed, n_states=a.states)
    c = g.compile()
    pw = third_order(a.n, a.seed, n_states=a.states, degree=4.0, triples_per_variable=0).compile()
    names = a.solvers or solvers.registered()
    rows = []
    for name in names:
        cls = solvers.get(name)
        if not cls.is_available():
            rows.append({"solver": name, "instance": "third_order", "available": False})
            print(f"{name:>12}  unavailable")
            continue
        row = _time(cls, c, a.limit, "third_order")
        rows.append(row)
        if row["status"] == "UNSUPPORTED":
            rows.append(_time(cls, pw, a.limit, "pairwise"))
    summary = {
        "instance": {"family": "third_order", "n": a.n, "n_states": a.states, "seed": a.seed,
                     "pairs": int(len(c.edges)), "triples": int(sum(len(h) for h in c.higher))},
        "pairwise_instance": {"family": "third_order", "n": a.n, "n_states": a.states,
                              "seed": a.seed, "degree": 4.0, "triples_per_variable": 0,
                              "pairs": int(len(pw.edges))},
        "time_limit": a.limit,
        "bound_s": a.limit + 0.5,
        "all_within": all(r.get("within", True) for r in rows),
        "max_outer_time": max((r["outer_time"] for r in rows if "outer_time" in r), default=0.0),
        "load_average": os.getloadavg(),
        "runs": rows,
    }
    if a.out:
        with open(a.out, "w") as f:
            json.dump(summary, f, indent=1)
    print("all within limit + 0.5 s:", summary["all_within"])
    return 0 if summary["all_within"] else 1


def _time(cls, graph, limit: float, instance: str) -> dict:
    name = cls.name
    row = {"solver": name, "instance": instance, "available": True}
    params = {"time_limit": limit} if "time_limit" in cls.param_names() else {}
    t0 = time.perf_counter()
    try:
        r = cls(**params).solve(graph)
        outer = time.perf_counter() - t0
        d = r.to_dict()
        row.update(status=r.status.value, stop_reason=r.stop_reason.value, energy=d["energy"],
                   bound=d["bound"], wall_time=r.wall_time, outer_time=outer)
    except solvers.UnsupportedGraph as exc:
        outer = time.perf_counter() - t0
        row.update(status="UNSUPPORTED", error=str(exc)[:200], wall_time=outer, outer_time=outer)
    row["time_limit_param"] = bool(params)
    row["within"] = row["outer_time"] <= limit + 0.5
    print(f"{name:>12} {instance:>12} {row['status']:>12} {row.get('stop_reason', '-'):>15}  "
          f"wall {row['wall_time']:.3f}  outer {row['outer_time']:.3f}  "
          f"energy {row.get('energy')}  {'ok' if row['within'] else 'OVER'}", flush=True)
    return row


if __name__ == "__main__":
    sys.exit(main())
