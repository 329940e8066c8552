"""Build a small factor graph by hand and solve it with every available solver.

    python examples/build_and_solve.py            # a 3x4 grid with a few extras
    python examples/build_and_solve.py --quick    # the same, short time limits (used by tests)

Prints one row per solver: energy, proven bound, status and time. Exact solvers agree on the
energy; heuristics may sit above it; solvers that cannot take this graph say why.
"""

from __future__ import annotations

import argparse

import numpy as np

import factors
import solvers


def build(seed: int = 0) -> factors.FactorGraph:
    """A 3x4 grid of 3-state variables, a triple factor and two hard constraints."""
    rng = np.random.default_rng(seed)
    g = factors.FactorGraph()
    names = [f"r{r}c{c}" for r in range(3) for c in range(4)]
    v = g.add_variables(len(names), n_states=3, names=names)
    g.add_unaries(v, rng.normal(size=(len(v), 3)))
    grid = v.reshape(3, 4)
    edges = np.concatenate(
        [
            np.stack([grid[:, :-1].ravel(), grid[:, 1:].ravel()], 1),  # horizontal
            np.stack([grid[:-1, :].ravel(), grid[1:, :].ravel()], 1),  # vertical
        ]
    )
    potts = 0.8 * (1 - np.eye(3))  # one shared table for every edge
    g.add_pairwise(edges, potts)
    g.add(factors.TableFactor(("r0c0", "r1c1", "r2c2"), rng.normal(size=(3, 3, 3)), name="diag"))
    g.add(factors.MutualExclusion(("r0c0", "r2c3"), states=(2, 2)))  # not both in state 2
    g.add(factors.ForbiddenAssignments(("r1c2",), [[0]]))  # r1c2 may not take state 0
    return g


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short time limits")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    g = build(args.seed)
    print(g)
    limit = 5.0 if args.quick else 30.0
    rows = []
    for name in solvers.available():
        cls = solvers.get(name)
        params = {"time_limit": limit} if "time_limit" in cls.param_names() else {}
        solver = cls(**params)
        if not solver.supports(g):
            rows.append((name, None, None, "unsupported", 0.0))
            continue
        r = solver.solve(g)
        rows.append((name, r.energy, r.bound, r.status.value, r.wall_time))
    print(f"{'solver':14s} {'energy':>12s} {'bound':>12s} {'status':>14s} {'time [s]':>9s}")
    for name, e, b, st, t in rows:
        es = "-" if e is None else f"{e:12.6f}"
        bs = "-" if b is None else f"{b:12.6f}"
        print(f"{name:14s} {es:>12s} {bs:>12s} {st:>14s} {t:9.4f}")
    exact = [e for n, e, _, st, _ in rows if st == "OPTIMAL" and e is not None]
    assert exact and max(exact) - min(exact) < 1e-5, "proven optima disagree"
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
