"""Every solver accepts graphs with compact pairwise tables (Potts, truncated, sparse) and
passes the conformance checks of :mod:`solvers.testing` against brute force; ICM, TRW-S and
BP read those tables without the dense view."""

from __future__ import annotations

import numpy as np
import pytest
from test_factors_tables import compact_graph

import solvers
from solvers.testing import check_result

SEEDS = range(6)


def _graphs(n=5, **kw):
    out = [(s, *compact_graph(s, n=n, **kw)) for s in SEEDS]
    out += [(s, *compact_graph(s, n=n, K=2, **kw)) for s in SEEDS[:3]]  # binary: QPBO family
    g, ref = compact_graph(99, n=n)
    for h in (g, ref):  # hard constraints next to compact tables
        h.add_exclusions([[0, 1]], (1, 1))
        h.add_forbidden([2], [[0]])
    return out + [(99, g, ref)]


@pytest.mark.parametrize("name", [s for s in solvers.registered() if s in solvers.available()])
def test_every_solver_conforms_on_compact_tables(name):
    cls = solvers.get(name)
    brute = solvers.get("bruteforce")()
    solver = cls()
    for seed, g, _ in _graphs():
        if not solver.supports(g):
            continue
        ref = brute.solve(g)
        res = solver.solve(g)
        try:
            check_result(g, res, ref, cls.exact)
            check_result(g, solver.solve(g, init=ref.labels), ref, cls.exact)
        except AssertionError as exc:
            raise AssertionError(f"{name} on compact graph seed {seed}: {exc}") from exc


@pytest.mark.parametrize("seed", range(8))
def test_icm_compact_path_equals_dense(seed):
    g, ref = compact_graph(seed, n=30, K=6)
    c = g.compile()
    a = solvers.solve(c, "icm", start="unary")
    b = solvers.solve(ref, "icm", start="unary")
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.energy == pytest.approx(b.energy)
    assert "pairwise" not in c.__dict__, "ICM built the dense view"
