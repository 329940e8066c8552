"""Instance families: seeded, shaped like their OpenGM / UAI classes."""

import numpy as np
import pytest

import solvers
from solvers import families


@pytest.mark.parametrize("name,size", [("surface", 120), ("pedigree", 200), ("potts", 64),
                                       ("protein", 30), ("chairs", 50), ("third_order", 30)])
def test_seeded_and_deterministic(name, size):
    a = families.make(name, size, 3).compile()
    b = families.make(name, size, 3).compile()
    x = a.unary_argmin()
    assert a.n_variables == b.n_variables
    assert np.array_equal(a.unary, b.unary) and np.array_equal(a.edges, b.edges)
    assert a.energy(x) == b.energy(x)
    c = families.make(name, size, 4).compile()
    assert not (np.array_equal(a.unary, c.unary) and a.n_variables == c.n_variables)


def test_surface_shape():
    g = families.surface_labelling(300, 0).compile()
    assert g.n_variables == 300 and g.max_states == 7 and g.max_arity == 3
    assert len(g.higher[0]) > 500 and (g.unary >= 0).all()


def test_pedigree_is_feasible_with_zeros():
    g = families.pedigree(400, 1).compile()
    assert g.max_states == 3 and g.has_hard
    r = solvers.solve(g, "cpsat", time_limit=60)
    assert r.status == solvers.Status.OPTIMAL and np.isfinite(r.energy)


def test_small_families_against_brute_force():
    for name, size in [("pedigree", 9), ("potts", 9), ("protein", 5), ("surface", 6)]:
        g = families.make(name, size, 0)
        ref = solvers.solve(g, "bruteforce")
        r = solvers.solve(g, "hybrid")
        assert r.status == solvers.Status.OPTIMAL and np.isclose(r.energy, ref.energy)
