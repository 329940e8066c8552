"""Domain restriction: the residual's energy is the original energy on every alive labeling."""

import itertools

import numpy as np
import pytest

from solvers.reduce import restrict
from solvers.testing import conformance_graph


@pytest.mark.parametrize("seed", range(60))
def test_restricted_energy_matches(seed):
    g = conformance_graph(seed).compile()
    rng = np.random.default_rng(seed)
    alive = (rng.random((g.n_variables, g.max_states)) < 0.6) & g.state_mask
    pick = np.argmax(g.state_mask * rng.random(g.state_mask.shape), axis=1)
    alive[np.arange(g.n_variables), pick] = True
    R = restrict(g, alive)
    rg = R.graph.compile()
    doms = [np.flatnonzero(alive[i]) for i in range(g.n_variables)]
    for xs in itertools.product(*doms):
        x = np.array(xs, dtype=np.int64)
        y = R.project(x)
        assert y is not None and np.array_equal(R.lift(y), x)
        e = float(g.energy(x))
        er = np.inf if R.infeasible else float(rg.energy(y)) + R.constant
        assert (np.isinf(e) and np.isinf(er)) or np.isclose(e, er), (x, e, er)


def test_pruned_state_is_not_projected():
    g = conformance_graph(3).compile()
    alive = g.state_mask.copy()
    alive[0, 1:] = False
    R = restrict(g, alive)
    x = np.zeros(g.n_variables, np.int64)
    x[0] = 1
    assert R.project(x) is None


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_low_degree_elimination_is_exact(degree):
    import solvers
    from solvers.reduce import eliminate_low_degree

    for seed in range(40):
        g = conformance_graph(seed).compile()
        L = eliminate_low_degree(g, degree)
        ref = solvers.solve(g, "bruteforce")
        rg = L.graph.compile()
        if rg.n_variables:
            rr = solvers.solve(rg, "bruteforce")
            y, val = rr.labels, rr.energy + L.constant
        else:
            y, val = np.zeros(0, np.int64), L.constant
        if ref.status == solvers.Status.INFEASIBLE:
            assert np.isinf(val)
            continue
        assert np.isclose(val, ref.energy)
        assert np.isclose(g.energy(L.lift(y)), ref.energy)


def test_low_degree_shrinks_a_pedigree():
    from solvers.families import pedigree
    from solvers.reduce import eliminate_low_degree

    g = pedigree(400, 0).compile()
    L = eliminate_low_degree(g, 3)
    assert len(L.kept) < 0.6 * g.n_variables


def test_absorb_pairwise_keeps_the_energy():
    from solvers.families import surface_labelling
    from solvers.reduce import absorb_pairwise

    g = surface_labelling(40, 2).compile()
    a = absorb_pairwise(g).compile()
    assert not len(a.edges) and len(a.higher[0]) == len(g.higher[0])
    X = np.random.default_rng(0).integers(0, 7, size=(20, g.n_variables))
    assert np.allclose(a.energy(X), g.energy(X))
