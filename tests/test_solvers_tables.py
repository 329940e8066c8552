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
    for seed in range(99, 105):  # hard constraints next to compact tables
        g, ref = compact_graph(seed, n=n)
        rng = np.random.default_rng(seed)
        ns = g.compile().n_states
        for h in (g, ref):
            h.add_exclusions([[0, 1]], (1, 1))
            h.add_forbidden([2], [[int(rng.integers(ns[2]))]])
            h.add_forbidden([3, 4], [[0, 0], [1, 1]])
            h.add_at_most_one([1, 2, 4], [0, 0, 0])
            if seed == 104:  # infeasible: every state of variable 0 forbidden
                h.add_forbidden([0], np.arange(ns[0])[:, None])
        out.append((seed, g, ref))
    return out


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


def grid(h, w, K, seed, kinds=("potts", "truncated_linear", "truncated_quadratic", "sparse")):
    """An h x w grid, one table kind per edge, and its dense equivalent."""
    from factors import FactorGraph

    rng = np.random.default_rng(seed)
    n = h * w
    idx = np.arange(n).reshape(h, w)
    e = np.concatenate([np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
                        np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1)])
    g, ref = FactorGraph(), FactorGraph()
    U = rng.normal(0, 2, size=(n, K))
    for x in (g, ref):
        x.add_variables(n, K)
        x.add_unaries(np.arange(n), U)
    d = np.arange(K)[:, None] - np.arange(K)[None, :]
    for k, (a, b) in enumerate(e):
        kind = kinds[k % len(kinds)]
        w_ = float(rng.uniform(0.2, 1.5))
        if kind == "potts":
            g.add_potts([[a, b]], w_)
            t = w_ * (d != 0)
        elif kind == "truncated_linear":
            g.add_truncated_linear([[a, b]], w_, 2.0)
            t = w_ * np.minimum(np.abs(d), 2.0)
        elif kind == "truncated_quadratic":
            g.add_truncated_quadratic([[a, b]], w_, 5.0)
            t = w_ * np.minimum(d * d, 5.0)
        elif kind == "sparse":
            st = np.array([[0, 1], [2, 2]]) % K
            st = np.unique(st, axis=0)
            vals = rng.normal(size=len(st))
            g.add_sparse_pairwise([[b, a]], w_, st, vals)  # swapped on purpose
            t = np.full((K, K), w_)
            t[st[:, 1], st[:, 0]] = vals
        else:
            t = rng.normal(size=(K, K))
            g.add_pairwise([[a, b]], t)
        ref.add_pairwise([[a, b]], t)
    return g, ref


@pytest.mark.parametrize("seed", range(3))
def test_compact_messages_bound_decode_equal_dense(seed):
    from solvers.message_passing import MPGraph, decode, trws_bound
    from solvers.trws import CompactMP, _compact_bound, _compact_decode

    kinds = ("potts", "truncated_linear", "truncated_quadratic", "sparse", "dense")
    g, _ = grid(4, 5, 5, seed, kinds)
    c = g.compile()
    cm = CompactMP(c, np.asarray(c.unary), seed)
    dm = MPGraph.build(np.asarray(c.unary), c.edges, c.pairwise, seed)
    rng = np.random.default_rng(seed)
    H = 2 * len(c.edges)
    M = rng.normal(size=(H, 5))
    src = rng.normal(size=(H, 5))
    hs = np.arange(H)
    np.testing.assert_allclose(cm.message(hs, src, M), dm.message(hs, src, M), atol=1e-10)
    assert _compact_bound(cm, M) == pytest.approx(trws_bound(dm, M), rel=1e-12)
    np.testing.assert_array_equal(_compact_decode(cm, M), decode(dm, M))


@pytest.mark.parametrize("name", ["trws", "bp"])
def test_trws_bp_compact_equal_dense_and_build_no_dense_view(name):
    g, ref = grid(8, 8, 6, 1)
    c = g.compile()
    a = solvers.solve(c, name, max_iter=30)
    b = solvers.solve(ref, name, max_iter=30)
    assert a.info.get("compact_tables") is True
    assert "pairwise" not in c.__dict__, f"{name} built the dense view"
    assert a.energy == pytest.approx(b.energy, rel=1e-9)
    if name == "trws":
        np.testing.assert_allclose(a.info["bounds"], b.info["bounds"], rtol=1e-9)


@pytest.mark.parametrize("name", ["trws", "bp"])
def test_trws_bp_compact_with_hard_constraints_build_no_dense_view(name):
    g, _ = grid(6, 6, 5, 2)
    g.add_exclusions([[0, 1], [5, 6]], (1, 1))
    g.add_forbidden([7], [[0], [1]])
    c = g.compile()
    r = solvers.solve(c, name, max_iter=20)
    assert r.info["compact_tables"] and r.info["hard_constraints"] == "penalty+repair"
    assert np.isfinite(r.energy) and bool(c.is_feasible(r.labels))
    assert "pairwise" not in c.__dict__
