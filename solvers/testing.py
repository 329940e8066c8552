"""The conformance suite every registered solver passes: :func:`check_solver`, :func:`run_conformance`.

The graphs come from one seeded generator, :func:`conformance_graph`: 1-8 variables of 2-4
states, unary and pairwise tables, compact pairwise tables (Potts, truncated linear and
quadratic, sparse), factors of arity 3 and 4, hard exclusions, forbidden
assignments (arity 1-3) and at-most-one groups, about 1 graph in 7 infeasible (some by
construction, some by chance). :func:`check_solver` draws seeds with hypothesis for one
solver; :func:`run_conformance` (``python -m solvers.testing --graphs 600``) runs a fixed
range of seeds over every registered and available solver and writes a JSON summary. Each
result is compared with ``bruteforce``:

- labels complete (shape ``[n]``, int64) and in range;
- ``energy`` equals ``graph.energy(labels)``;
- ``bound <= optimum <= energy`` (up to the reported quantisation tolerance);
- exact solvers (``Solver.exact``) reach the optimum with ``Status.OPTIMAL``; any solver
  claiming ``OPTIMAL`` is optimal;
- a feasible labeling whenever one exists; ``INFEASIBLE`` when none does (heuristics may say
  ``UNKNOWN`` instead), never ``OPTIMAL``/``FEASIBLE`` with infinite energy;
- trace times non-decreasing and best energies non-increasing;
- ``get_params()`` round-trips through the constructor;
- ``Solver.solve`` had nothing to correct (``info["contract"]`` absent).

Example (in a test file)::

    from solvers.testing import check_solver

    def test_icm_conforms():
        check_solver("icm", max_examples=30)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from factors import FactorGraph

from .base import Solver, SolveResult, Status, StopReason, get
from .families import random_graph

__all__ = [
    "GraphSeed",
    "GraphSpec",
    "check_result",
    "check_solver",
    "conformance_graph",
    "graph_specs",
    "run_conformance",
]


@dataclass(frozen=True)
class GraphSpec:
    """Arguments of :func:`solvers.families.random_graph` for one test graph."""

    n: int
    seed: int
    n_states: Any
    degree: float
    submodular: bool
    n_higher: int
    n_forbidden: int
    n_at_most_one: int
    n_exclusions: int

    def build(self) -> FactorGraph:
        return random_graph(
            self.n,
            self.seed,
            n_states=self.n_states,
            degree=self.degree,
            submodular=self.submodular,
            n_higher=self.n_higher,
            n_forbidden=self.n_forbidden,
            n_at_most_one=self.n_at_most_one,
            n_exclusions=self.n_exclusions,
        )


def conformance_graph(
    seed: int,
    *,
    binary_only: bool = False,
    max_arity: int | None = 4,
    hard: bool = True,
    max_n: int = 8,
) -> FactorGraph:
    """One small random test graph, the same for the same arguments.

    1..``max_n`` variables (2 states, or 2-4 states each unless ``binary_only``); unaries;
    pairwise tables (submodular ones now and then on binary graphs); up to 2 factors of
    arity 3 or 4 (within ``max_arity``); with ``hard``: exclusions, forbidden assignments of
    arity 1-3 (<= 2 for pairwise scopes) and at-most-one groups; in half the graphs 1-3
    compact pairwise tables (Potts, truncated linear / quadratic, sparse); one graph in 10 is made
    infeasible on purpose by one of four constructions (every state of a variable forbidden,
    every joint state of a pair forbidden, the same by exclusions alone, at-most-one against
    forced literals), so with those random constraints make infeasible about 1 in 7 is
    (88 of seeds 0-599).

    Examples
    --------
    >>> g = conformance_graph(3).compile()
    >>> 1 <= g.n_variables <= 8 and g.max_states <= 4
    True
    """
    rng = np.random.default_rng([int(seed), 15])
    n = int(rng.integers(1, max_n + 1))
    if binary_only or rng.random() < 0.4:
        ns = np.full(n, 2, np.int64)
    else:
        ns = rng.integers(2, 5, size=n)
    top_arity = 4 if max_arity is None else int(max_arity)
    g = FactorGraph()
    v = g.add_variables(n, [int(k) for k in ns])
    scale = float(rng.choice([0.5, 1.0, 3.0]))
    for k in np.unique(ns):
        sel = np.flatnonzero(ns == k)
        g.add_unaries(v[sel], rng.normal(0.0, scale, size=(len(sel), int(k))))
    if n >= 2 and top_arity >= 2:
        m = int(rng.integers(0, 2 * n))
        binary = bool(np.all(ns == 2))
        submodular = binary and rng.random() < 0.3
        for _ in range(m):
            a, b = (int(x) for x in rng.choice(n, 2, replace=False))
            t = rng.normal(0.0, scale, size=(int(ns[a]), int(ns[b])))
            if submodular:
                t[1, 1] -= max(0.0, t[0, 0] + t[1, 1] - t[0, 1] - t[1, 0])
            g.add_pairwise([[a, b]], t)
    if top_arity >= 3:
        for _ in range(int(rng.integers(0, 3))):
            a = int(rng.integers(3, top_arity + 1))
            if n < a:
                break
            sc = rng.choice(n, a, replace=False)
            g.add_factor(sc, rng.normal(0.0, scale, size=tuple(int(k) for k in ns[sc])))
    if n >= 2 and top_arity >= 2:
        _add_compact(g, np.random.default_rng([int(seed), 16]), ns, n, scale)
    if not hard:
        return g
    # random hard constraints (may make the graph infeasible by chance)
    for _ in range(int(rng.integers(0, 4))):
        if n < 2:
            break
        sc = rng.choice(n, 2, replace=False)
        g.add_exclusions([sc], [int(rng.integers(ns[s])) for s in sc])
    for _ in range(int(rng.integers(0, 4))):
        a = int(rng.integers(1, min(3, n, 2 if top_arity <= 2 else 3) + 1))
        sc = rng.choice(n, a, replace=False)
        g.add_forbidden(sc, [[int(rng.integers(ns[s])) for s in sc]])
    for _ in range(int(rng.integers(0, 3))):
        if n < 2:
            break
        k = int(rng.integers(2, min(4, n) + 1))
        sc = rng.choice(n, k, replace=False)
        g.add_at_most_one(sc, [int(rng.integers(ns[s])) for s in sc])
    if rng.random() < 1 / 10:
        _make_infeasible(g, rng, ns, n)
    return g


def _add_compact(g: FactorGraph, rng, ns, n: int, scale: float) -> None:
    """Half the graphs get 1-3 compact pairwise tables (Potts, truncated linear / quadratic,
    sparse), stored by parameter: every solver meets them (from their own stream, so the
    graph's other factors and its feasibility are those of the seed without them)."""
    if rng.random() >= 0.5:
        return
    for _ in range(int(rng.integers(1, 4))):
        e = [[int(x) for x in rng.choice(n, 2, replace=False)]]
        kind = int(rng.integers(0, 4))
        trunc = float(rng.choice([1.0, 2.0, np.inf]))
        if kind == 0:
            g.add_potts(e, float(rng.normal(0.0, scale)))
        elif kind == 1:
            g.add_truncated_linear(e, float(abs(rng.normal(0.0, scale))), trunc)
        elif kind == 2:
            g.add_truncated_quadratic(e, float(abs(rng.normal(0.0, scale))), trunc)
        else:
            a, b = e[0]
            m = int(rng.integers(1, 4))
            st = np.stack([rng.integers(0, ns[a], m), rng.integers(0, ns[b], m)], axis=1)
            st = np.unique(st, axis=0)
            g.add_sparse_pairwise(e, float(rng.normal(0.0, scale)), st, rng.normal(0.0, scale, len(st)))


def _make_infeasible(g: FactorGraph, rng, ns, n: int) -> None:
    kind = int(rng.integers(0, 4)) if n >= 2 else 0
    if kind == 0:  # every state of one variable forbidden
        u = int(rng.integers(n))
        for s in range(int(ns[u])):
            g.add_forbidden([u], [[s]])
    elif kind == 1:  # every joint state of a pair forbidden (forbidden pairs and exclusions)
        a, b = (int(x) for x in rng.choice(n, 2, replace=False))
        for sa in range(int(ns[a])):
            for sb in range(int(ns[b])):
                if rng.random() < 0.5:
                    g.add_forbidden([a, b], [[sa, sb]])
                else:
                    g.add_exclusions([[a, b]], [sa, sb])
    elif kind == 2:  # exclusions alone rule out every joint state of a pair (a 2-SAT core
        # on binary variables)
        a, b = (int(x) for x in rng.choice(n, 2, replace=False))
        pairs = [(sa, sb) for sa in range(int(ns[a])) for sb in range(int(ns[b]))]
        g.add_exclusions([[a, b]] * len(pairs), np.array(pairs))
    else:  # at-most-one over literals that singles force true
        k = int(rng.integers(2, min(4, n) + 1))
        sc = rng.choice(n, k, replace=False)
        st = [int(rng.integers(ns[s])) for s in sc]
        g.add_at_most_one(sc, st)
        for s, x in zip(sc[:2], st[:2], strict=True):
            for other in range(int(ns[s])):
                if other != x:
                    g.add_forbidden([int(s)], [[other]])


@dataclass(frozen=True)
class GraphSeed:
    """A :func:`conformance_graph` call (what hypothesis draws in :func:`check_solver`)."""

    seed: int
    binary_only: bool = False
    max_arity: int | None = 4
    hard: bool = True
    max_n: int = 8

    def build(self) -> FactorGraph:
        return conformance_graph(
            self.seed, binary_only=self.binary_only, max_arity=self.max_arity,
            hard=self.hard, max_n=self.max_n,
        )


def graph_specs(
    *,
    binary_only: bool = False,
    max_arity: int | None = None,
    max_n: int = 8,
    hard: bool = True,
):
    """A hypothesis strategy of :class:`GraphSeed` within a solver's declared scope."""
    from hypothesis import strategies as st

    arity = 4 if max_arity is None else min(4, int(max_arity))
    return st.builds(
        GraphSeed, seed=st.integers(0, 2**31 - 1), binary_only=st.just(binary_only),
        max_arity=st.just(arity), hard=st.just(hard), max_n=st.just(max_n),
    )


def _tolerance(opt: float, res: SolveResult) -> float:
    q = float(res.info.get("quantization_error", 0.0)) if res.info else 0.0
    return 1e-7 * (1.0 + abs(opt)) + 2.0 * q + 1e-9


def check_result(graph: FactorGraph, res: SolveResult, ref: SolveResult, exact: bool) -> None:
    """Assert one result against the brute-force reference ``ref`` (see module docstring)."""
    c = graph.compile()
    n = c.n_variables
    lab = res.labels
    assert isinstance(res, SolveResult), type(res)
    assert lab.shape == (n,) and lab.dtype == np.int64, (lab.shape, lab.dtype)
    assert np.all((lab >= 0) & (lab < c.n_states)), f"labels out of range: {lab}"
    e = float(c.energy(lab))
    assert e == res.energy or np.isclose(e, res.energy, rtol=1e-12, atol=1e-12), (e, res.energy)
    assert isinstance(res.status, Status)
    assert isinstance(res.stop_reason, StopReason)
    assert res.wall_time >= 0
    # Solver.solve corrected a dishonest claim (OPTIMAL without a proof, a bound above the
    # energy, FEASIBLE with infinite energy): a violation even though the result is now honest
    assert "contract" not in res.info, f"claims corrected by the wrapper: {res.info['contract']}"
    times = [p.time for p in res.trace]
    assert times == sorted(times), "trace times go backwards"
    es = [p.energy for p in res.trace]
    assert all(b <= a + 1e-12 for a, b in zip(es, es[1:], strict=False)), "trace best energy rose"
    if ref.status == Status.INFEASIBLE:
        assert np.isinf(res.energy)
        allowed = {Status.INFEASIBLE} if exact else {Status.INFEASIBLE, Status.UNKNOWN}
        assert res.status in allowed, f"no feasible labeling exists, status {res.status}"
        return
    opt = ref.energy
    tol = _tolerance(opt, res)
    assert np.isfinite(res.energy), (
        f"a feasible labeling exists (optimum {opt}) but the solver returned energy "
        f"{res.energy} with status {res.status}"
    )
    assert res.status not in (Status.INFEASIBLE,), "claims INFEASIBLE on a feasible graph"
    assert res.energy >= opt - tol, f"energy {res.energy} below the optimum {opt}"
    if res.bound is not None:
        assert res.bound <= opt + tol, f"bound {res.bound} above the optimum {opt}"
    if exact or res.status == Status.OPTIMAL:
        assert res.energy <= opt + tol, f"energy {res.energy} above the optimum {opt}"
    if exact:
        assert res.status == Status.OPTIMAL, f"exact solver returned {res.status}"
    if res.persistent is not None:
        assert res.persistent.shape == (n,)


def check_solver(
    name: str | type[Solver],
    params: dict | None = None,
    *,
    max_examples: int = 25,
    max_n: int = 8,
    hard: bool = True,
    exact: bool | None = None,
) -> None:
    """Run the conformance checks on solver ``name`` (raises AssertionError on failure).

    Parameters
    ----------
    name : str or Solver subclass
    params : dict, optional
        Hyper-parameters for the constructor.
    max_examples : int
        Hypothesis examples (graphs).
    max_n : int
        Largest graph (variables); at most 4 states, so brute force stays cheap.
    hard : bool
        Include hard constraints.
    exact : bool, optional
        Override ``Solver.exact`` (e.g. an exact solver run with a tiny time limit).
    """
    from hypothesis import HealthCheck, given, settings

    cls = get(name) if isinstance(name, str) else name
    params = dict(params or {})
    solver = cls(**params)
    got = solver.get_params()
    assert set(params) <= set(got), f"get_params misses {set(params) - set(got)}"
    assert cls(**got).get_params() == got, "get_params does not round-trip"
    is_exact = cls.exact if exact is None else exact
    brute = get("bruteforce")()

    @settings(
        max_examples=max_examples,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        spec=graph_specs(
            binary_only=cls.binary_only, max_arity=cls.max_arity, max_n=max_n, hard=hard
        )
    )
    def _check(spec: GraphSeed) -> None:
        g = spec.build()
        if not solver.supports(g):
            return
        ref = brute.solve(g)
        res = solver.solve(g)
        try:
            check_result(g, res, ref, is_exact)
            if ref.status != Status.INFEASIBLE:
                res2 = solver.solve(g, init=ref.labels)
                check_result(g, res2, ref, is_exact)
        except AssertionError as exc:
            raise AssertionError(f"{cls.name} on {spec}: {exc}") from exc

    _check()


def run_conformance(
    graphs: int = 600,
    *,
    seed: int = 0,
    solvers: list[str] | None = None,
    with_init: bool = True,
    progress: bool = False,
) -> dict:
    """Every registered and available solver (or ``solvers``) on the graphs
    ``conformance_graph(seed + i)``, ``i < graphs``, checked by :func:`check_result` against
    brute force (and once more from the optimum as ``init`` when ``with_init``).

    Returns a JSON-friendly summary: per solver the graphs run, skipped as unsupported,
    violations (with the first few messages and their seeds), statuses seen; and how many
    graphs were infeasible.
    """
    import time as _time

    from .base import available, registered

    names = [s for s in (solvers or registered()) if s in available()]
    brute = get("bruteforce")()
    per = {
        nm: {"run": 0, "unsupported": 0, "violations": 0, "examples": [], "statuses": {},
             "stop_reasons": {}, "seconds": 0.0}
        for nm in names
    }
    n_infeasible = 0
    t0 = _time.perf_counter()
    for i in range(graphs):
        gs = seed + i
        g = conformance_graph(gs)
        c = g.compile()
        ref = brute.solve(c)
        n_infeasible += ref.status == Status.INFEASIBLE
        for nm in names:
            cls = get(nm)
            rec = per[nm]
            solver = cls()
            if not solver.supports(c):
                rec["unsupported"] += 1
                continue
            rec["run"] += 1
            t = _time.perf_counter()
            try:
                res = solver.solve(c)
                check_result(g, res, ref, cls.exact)
                rec["statuses"][res.status.value] = rec["statuses"].get(res.status.value, 0) + 1
                sr = res.stop_reason.value
                rec["stop_reasons"][sr] = rec["stop_reasons"].get(sr, 0) + 1
                if with_init and ref.status != Status.INFEASIBLE:
                    check_result(g, solver.solve(c, init=ref.labels), ref, cls.exact)
            except Exception as exc:  # noqa: BLE001 - a crash is a violation too
                rec["violations"] += 1
                if len(rec["examples"]) < 5:
                    rec["examples"].append({"seed": gs, "error": f"{type(exc).__name__}: {exc}"[:300]})
            rec["seconds"] += _time.perf_counter() - t
        if progress and (i + 1) % 50 == 0:
            bad = sum(r["violations"] for r in per.values())
            print(f"{i + 1}/{graphs} graphs, {bad} violations, {_time.perf_counter() - t0:.0f} s",
                  flush=True)
    for rec in per.values():
        rec["seconds"] = round(rec["seconds"], 3)
    return {
        "graphs": graphs,
        "seed": seed,
        "infeasible_graphs": int(n_infeasible),
        "with_init": with_init,
        "solvers": per,
        "total_violations": int(sum(r["violations"] for r in per.values())),
        "seconds": round(_time.perf_counter() - t0, 1),
    }


def main(argv=None) -> int:
    """``python -m solvers.testing --graphs 600 [--seed 0] [--solvers ...] [--out FILE]``."""
    import argparse
    import json

    ap = argparse.ArgumentParser(
        prog="python -m solvers.testing",
        description="Conformance run of every registered solver against brute force.",
    )
    ap.add_argument("--graphs", type=int, default=600)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solvers", nargs="*", default=None)
    ap.add_argument("--no-init", action="store_true", help="skip the second solve from the optimum")
    ap.add_argument("--out", default=None, help="write the JSON summary here")
    a = ap.parse_args(argv)
    summary = run_conformance(a.graphs, seed=a.seed, solvers=a.solvers, with_init=not a.no_init,
                              progress=True)
    text = json.dumps(summary, indent=1)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    for nm, r in summary["solvers"].items():
        print(f"{nm:>12}: {r['run']:4d} run, {r['unsupported']:4d} unsupported, "
              f"{r['violations']} violations")
    print(f"infeasible graphs: {summary['infeasible_graphs']}/{summary['graphs']}; "
          f"total violations: {summary['total_violations']}")
    return 0 if summary["total_violations"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
