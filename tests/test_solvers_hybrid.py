"""Hybrid exact solver, variable elimination, decomposition."""

import numpy as np
import pytest

import factors
import solvers
from solvers.families import chairs
from solvers.testing import check_solver


@pytest.mark.parametrize("name,params", [
    ("hybrid", {}),
    ("hybrid", {"max_width": 1, "milp_max_size": 3}),  # forces HiGHS / CP-SAT components
    ("hybrid", {"max_width": 0, "dual_sweeps": 3}),  # the dual route: SRMP, pruning, residual
    ("hybrid", {"max_width": 0, "dual_sweeps": 60}),
    ("hybrid", {"max_width": 0, "dual_sweeps": 20, "low_degree": 0}),
    ("hybrid", {"max_width": 0, "low_degree": 1}),
    ("elimination", {}),
    ("decompose", {}),
    ("decompose", {"solver": "bruteforce"}),
])
def test_conforms(name, params):
    check_solver(name, params, max_examples=25)


def test_hybrid_matches_cpsat_on_chairs():
    g = chairs(150, seed=3).compile()
    h = solvers.solve(g, "hybrid")
    c = solvers.solve(g, "cpsat", time_limit=60)
    assert h.status == solvers.Status.OPTIMAL and c.status == solvers.Status.OPTIMAL
    assert np.isclose(h.energy, c.energy, atol=1e-5)
    assert h.bound <= c.energy + 1e-6


def test_hybrid_hard_duplicates():
    g = chairs(150, seed=4, hard_duplicates=True).compile()
    h = solvers.solve(g, "hybrid")
    c = solvers.solve(g, "cpsat", time_limit=60)
    assert h.status == solvers.Status.OPTIMAL
    assert np.isfinite(h.energy) and np.isclose(h.energy, c.energy, atol=1e-5)


def test_elimination_refuses_wide():
    g = solvers.families.random_graph(12, 0, degree=11.0).compile()
    with pytest.raises(solvers.UnsupportedGraph, match="width"):
        solvers.solve(g, "elimination", max_width=3)


def test_elimination_refuses_before_solving():
    # chairs N=3000 is far too wide for plain elimination: refused by the protocol's check
    # (supports() says so, solve raises UnsupportedGraph), not after building tables
    g = chairs(3000, seed=0).compile()
    s = solvers.get("elimination")()
    assert not s.supports(g)
    with pytest.raises(solvers.UnsupportedGraph, match="max_width=20"):
        s.solve(g)
    # the table limit is checked up front too (multi-state)
    g3 = solvers.families.random_graph(10, 1, n_states=6, degree=9.0).compile()
    with pytest.raises(solvers.UnsupportedGraph, match="max_table"):
        solvers.solve(g3, "elimination", max_table=1000)


def test_every_solver_refuses_consistently():
    # supports(g) False <=> solve raises UnsupportedGraph; True => a complete result
    f = factors.FactorGraph()
    v = f.add_variables(40)
    rng = np.random.default_rng(0)
    f.add_unaries(v, rng.normal(size=(40, 2)))
    grid = np.array([(i, i + 1) for i in range(39) if (i + 1) % 8] + [(i, i + 8) for i in range(32)])
    f.add_pairwise(grid, rng.normal(size=(len(grid), 2, 2)))
    f.add_factor([0, 1, 9], rng.normal(size=(2, 2, 2)))
    g = f.compile()
    params = {"elimination": {"max_width": 2}, "cpsat": {"time_limit": 20}, "milp": {"time_limit": 20}}
    for name in solvers.available():
        s = solvers.get(name)(**params.get(name, {}))
        if s.supports(g):
            r = s.solve(g)
            assert len(r.labels) == 40 and np.isfinite(r.energy), name
        else:
            with pytest.raises(solvers.UnsupportedGraph):
                s.solve(g)


def test_hybrid_worker_and_trace():
    g = chairs(400, seed=1).compile()
    one = solvers.solve(g, "hybrid")
    two = solvers.solve(g, "hybrid", workers=2, parallel_min_size=10)
    assert two.info["worker_components"] > 0  # the forked worker did solve components
    assert np.array_equal(one.labels, two.labels) and two.status == solvers.Status.OPTIMAL
    # the anytime trace: improving, its energies those of real labelings (incremental sums
    # over residual components equal the graph's energy at the end)
    es = [p.energy for p in one.trace]
    assert all(a >= b - 1e-9 for a, b in zip(es, es[1:], strict=False))
    assert len(es) > 2 and np.isclose(es[:-1], one.energy, rtol=0, atol=1e-9).any()


def test_decompose_refuses_up_front():
    # two components: 3 variables and 15 variables; bruteforce(2**10) can take the first only
    g = factors.FactorGraph()
    v = g.add_variables(18)
    g.add_pairwise([[0, 1], [1, 2]] + [[i, i + 1] for i in range(3, 17)], np.zeros((2, 2)))
    s = solvers.get("decompose")(solver="bruteforce", solver_params={"max_labelings": 2**10})
    assert not s.supports(g)
    with pytest.raises(solvers.UnsupportedGraph, match="component 1 .15 variables.*labelings"):
        s.solve(g)
    ok = solvers.solve(g, "decompose", solver="bruteforce")
    assert ok.status == solvers.Status.OPTIMAL and len(ok.labels) == len(v)


def test_cpsat_components_take_a_deterministic_work_limit():
    from solvers.base import Status, StopReason

    g = chairs(120, seed=3)
    # every residual component to CP-SAT (no elimination, no HiGHS)
    kw = {"max_width": 1, "milp_max_size": 0}
    full = solvers.solve(g, "hybrid", **kw)
    assert full.status == Status.OPTIMAL and full.info["methods"].get("cpsat")
    cut = [solvers.solve(g, "hybrid", cpsat_deterministic_time=1e-6, **kw) for _ in range(2)]
    assert all(r.status == Status.FEASIBLE and r.stop_reason == StopReason.ITERATION_LIMIT for r in cut)
    assert np.array_equal(cut[0].labels, cut[1].labels) and cut[0].energy >= full.energy
    roomy = solvers.solve(g, "hybrid", cpsat_deterministic_time=60.0, **kw)
    assert roomy.status == Status.OPTIMAL and roomy.energy == pytest.approx(full.energy)
    with pytest.raises(ValueError, match="cpsat_deterministic_time"):
        solvers.solve(g, "hybrid", cpsat_deterministic_time=-1.0)
    r = solvers.solve(g, "cpsat", max_deterministic_time=1e-6)
    assert r.stop_reason == StopReason.ITERATION_LIMIT and r.status in (Status.FEASIBLE, Status.UNKNOWN)
