"""MPLP on factors of any arity: a certified bound, checked against exact solvers."""

import numpy as np
import pytest

import solvers
from solvers import families, mplp
from solvers.testing import check_solver, conformance_graph


def test_conforms():
    check_solver("mplp", max_examples=30)


@pytest.mark.parametrize("seed", range(12))
def test_bound_below_brute_force_with_hard_constraints(seed):
    g = conformance_graph(seed)
    ref = solvers.solve(g, "bruteforce")
    r = solvers.solve(g, "mplp", max_sweeps=50)
    if ref.status == solvers.Status.INFEASIBLE:
        return
    assert r.bound is None or r.bound <= ref.energy + 1e-7
    # the per-label bounds are bounds too: the optimum's labels stay below its energy
    dp = mplp.dual_problem(g.compile())
    phi, b, _, _ = mplp.run_mplp(dp, max_sweeps=30)
    lb = mplp.label_bounds(dp, phi, b)
    assert np.all(lb[np.arange(len(ref.labels)), ref.labels] <= ref.energy + 1e-7)


def test_bound_monotone_and_tight_on_a_tree_of_triples():
    # a chain of triples is a hypertree: the LP is tight and MPLP reaches the optimum
    rng = np.random.default_rng(1)
    import factors
    g = factors.FactorGraph()
    v = g.add_variables(7, 3)
    g.add_unaries(v, rng.normal(size=(7, 3)))
    for i in range(0, 5, 2):
        g.add_factor([i, i + 1, i + 2], rng.normal(size=(3, 3, 3)))
    hist = []
    dp = mplp.dual_problem(g.compile())
    mplp.run_mplp(dp, max_sweeps=60, tol=0, on_sweep=lambda p, b, k: hist.append(b))
    assert all(b2 >= b1 - 1e-9 for b1, b2 in zip(hist, hist[1:], strict=False))
    ref = solvers.solve(g, "bruteforce")
    assert np.isclose(hist[-1], ref.energy, atol=1e-6)


def test_surface_bound_below_icm_and_pairwise_absorbed():
    g = families.surface_labelling(60, 0).compile()
    dp = mplp.dual_problem(g)
    assert [x.scopes.shape[1] for x in dp.groups] == [3]  # every Delaunay edge is in a triangle
    r = solvers.solve(g, "mplp", max_sweeps=100)
    icm = solvers.solve(g, "icm")
    assert r.bound <= min(r.energy, icm.energy) + 1e-9
    # absorbing changes nothing in the energy: same bound family, no absorption is looser
    dp2 = mplp.dual_problem(g, absorb=False)
    _, b2, _, _ = mplp.run_mplp(dp2, max_sweeps=100)
    assert b2 <= r.energy + 1e-9


def test_lp_certificate_is_a_bound():
    from solvers.milp import lp_certificate

    for seed in range(30):
        g = conformance_graph(seed)
        ref = solvers.solve(g, "bruteforce")
        c = lp_certificate(g)
        if c.bound is not None and np.isfinite(ref.energy):
            assert c.bound <= ref.energy + 1e-7


def test_hybrid_proves_surface_by_the_lp():
    g = families.surface_labelling(80, 0).compile()
    r = solvers.solve(g, "hybrid", time_limit=60)
    ref = solvers.solve(g, "milp", time_limit=120)
    assert r.status == solvers.Status.OPTIMAL and np.isclose(r.energy, ref.energy)
