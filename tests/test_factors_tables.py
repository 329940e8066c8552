"""Compact pairwise table types: validation, dense view, energies, messages, UAI export."""

from __future__ import annotations

import numpy as np
import pytest

from factors import (
    FactorError,
    FactorGraph,
    Potts,
    SparsePairwise,
    TruncatedLinear,
    TruncatedQuadratic,
    distance_messages,
    read_uai,
    write_uai,
)

KINDS = ("potts", "truncated_linear", "truncated_quadratic")


def compact_graph(seed: int, n: int = 6, K=None, sparse: bool = True, dense: bool = True):
    """A random graph with every pairwise type (and mixed state counts when K is None)."""
    rng = np.random.default_rng(seed)
    ns = rng.integers(2, 5, size=n) if K is None else np.full(n, K)
    g = FactorGraph()
    g.add_variables(n, [int(k) for k in ns])
    for i in range(n):
        g.add_unary(i, rng.normal(size=int(ns[i])))
    ref = FactorGraph()
    ref.add_variables(n, [int(k) for k in ns])
    for i in range(n):
        ref.add_unary(i, g.compile().unary[i, : ns[i]])

    def pair():
        a, b = (int(x) for x in rng.choice(n, 2, replace=False))
        return a, b

    for _ in range(2 * n):
        a, b = pair()
        kind = rng.integers(0, 5 if sparse else 3) if dense or sparse else rng.integers(0, 3)
        da, db = np.arange(ns[a])[:, None], np.arange(ns[b])[None, :]
        if kind == 0:
            w = float(rng.normal())
            g.add_potts([[a, b]], w)
            ref.add_pairwise([[a, b]], w * (da != db))
        elif kind == 1:
            w, t = float(rng.uniform(0, 2)), float(rng.choice([1.0, 1.5, 2.0, np.inf]))
            g.add_truncated_linear([[a, b]], w, t)
            ref.add_pairwise([[a, b]], w * np.minimum(np.abs(da - db), t))
        elif kind == 2:
            w, t = float(rng.uniform(0, 2)), float(rng.choice([1.0, 2.5, 4.0, np.inf]))
            g.add_truncated_quadratic([[a, b]], w, t)
            ref.add_pairwise([[a, b]], w * np.minimum((da - db) ** 2, t))
        elif kind == 3:
            d = float(rng.normal())
            m = int(rng.integers(0, 3))
            st = np.unique(np.stack([rng.integers(ns[a], size=m), rng.integers(ns[b], size=m)], 1),
                           axis=0)
            vals = rng.normal(size=len(st))
            g.add_sparse_pairwise([[a, b]], d, st, vals)
            t = np.full((ns[a], ns[b]), d)
            t[st[:, 0], st[:, 1]] = vals
            ref.add_pairwise([[a, b]], t)
        elif dense:
            t = rng.normal(size=(ns[a], ns[b]))
            g.add_pairwise([[a, b]], t)
            ref.add_pairwise([[a, b]], t)
    return g, ref


def all_labelings(ns):
    grids = np.meshgrid(*[np.arange(k) for k in ns], indexing="ij")
    return np.stack([x.ravel() for x in grids], 1)


@pytest.mark.parametrize("seed", range(12))
def test_energy_and_dense_view_equal_the_dense_equivalent(seed):
    g, ref = compact_graph(seed)
    c, r = g.compile(), ref.compile()
    assert c.has_compact or not len(c.edges) or len(c.dense_index) == len(c.edges)
    X = all_labelings(c.n_states)
    np.testing.assert_allclose(c.energy(X), r.energy(X), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(c.pairwise, r.pairwise, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(c.merged_pairwise[1], r.merged_pairwise[1], atol=1e-12)
    assert not c.pairwise.flags.writeable


def test_swapped_edges_and_objects():
    g = FactorGraph()
    g.add_variables(2, [3, 4], names=["a", "b"])
    g.add(Potts("b", "a", 1.5))
    g.add(TruncatedLinear("a", "b", 1.0, 2))
    g.add(TruncatedQuadratic("b", "a", 0.5, 3))
    g.add(SparsePairwise("b", "a", 0.25, {(3, 0): -1.0, (0, 2): 2.0}))
    for xa in range(3):
        for xb in range(4):
            d = xa - xb
            want = 1.5 * (d != 0) + min(abs(d), 2) + 0.5 * min(d * d, 3)
            want += {(3, 0): -1.0, (0, 2): 2.0}.get((xb, xa), 0.25)
            assert float(g.energy([xa, xb])) == pytest.approx(want)


def test_compact_memory_is_linear_in_edges():
    g = FactorGraph()
    n = 400
    g.add_variables(n, 16)
    e = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    g.add_potts(e, 1.0)
    c = g.compile()
    assert c.nbytes < 16 * 16 * 8 * len(e) / 10
    assert "pairwise" not in c.__dict__  # the dense view is built only when asked for
    assert c.pairwise.shape == (n - 1, 16, 16)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda g: g.add_potts([[0, 1]], np.nan), "weight of factor 0 is nan"),
        (lambda g: g.add_potts([[0, 1], [1, 2]], [1.0, np.inf]), "weight of factor 1 is inf"),
        (lambda g: g.add_truncated_linear([[0, 1]], -1.0, 2), "weight of factor 0 is -1.0"),
        (lambda g: g.add_truncated_linear([[0, 1]], 1.0, 0.0), "truncation of factor 0 is 0.0"),
        (lambda g: g.add_truncated_quadratic([[0, 1]], 1.0, np.nan), "truncation of factor 0 is nan"),
        (lambda g: g.add_truncated_quadratic([[0, 1]], 1.0, [1, 2, 3]), "truncation must be"),
        (lambda g: g.add_potts([[0, 0]], 1.0), "joins variable 0 to itself"),
        (lambda g: g.add_potts([[0, 9]], 1.0), "unknown variable 9"),
        (lambda g: g.add_sparse_pairwise([[0, 1]], np.nan, [[0, 0]], [1.0]), "default of factor 0"),
        (lambda g: g.add_sparse_pairwise([[0, 1]], 0.0, [[0, 0]], [np.inf]), "value of entry 0 is inf"),
        (lambda g: g.add_sparse_pairwise([[0, 1]], 0.0, [[0, 5]], [1.0]), "state 5 of variable 1"),
        (lambda g: g.add_sparse_pairwise([[0, 1]], 0.0, [[1, 1], [1, 1]], [1.0, 2.0]),
         r"state \(1, 1\) twice"),
        (lambda g: g.add_sparse_pairwise([[0, 1]], 0.0, [[1, 1]], [1.0], factor=[3]),
         "names factor 3"),
        (lambda g: g.add_sparse_pairwise([[0, 1]], 0.0, [[1, 1]], [1.0, 2.0]), "2 values"),
    ],
)
def test_validation_names_the_bad_value(call, match):
    g = FactorGraph()
    g.add_variables(3, 3)
    with pytest.raises(FactorError, match=match):
        call(g)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("truncations", [(0.5, 1.0, 2.0, 3.5, 9.0, np.inf), (0.5, 4.0, 9.0, 16.0),
                                         (1.0, 30.0)])
def test_distance_messages_equal_dense_min_convolution(kind, seed, truncations):
    # with inf or a large truncation the quadratic kind takes the parabola envelope, with small
    # finite ones the banded form
    rng = np.random.default_rng(seed)
    H, K = 50, int(rng.integers(1, 12))
    pre = rng.normal(0, 3, size=(H, K))
    pre[rng.random((H, K)) < 0.1] += 1e6  # padded-state-like penalties
    w = rng.uniform(0, 2, size=H) if kind != "potts" else rng.normal(size=H)
    w[:3] = 0.0
    T = rng.choice(truncations, size=H)
    d = np.arange(K)[:, None] - np.arange(K)[None, :]
    if kind == "potts":
        tab = w[:, None, None] * (d != 0)[None]
    elif kind == "truncated_linear":
        tab = w[:, None, None] * np.minimum(np.abs(d)[None], T[:, None, None])
    else:
        tab = w[:, None, None] * np.minimum((d * d)[None], T[:, None, None])
    want = (pre[:, :, None] + tab).min(axis=1)
    got = distance_messages(kind, pre, w, T)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_sparse_messages_and_rows_equal_dense(seed):
    rng = np.random.default_rng(seed)
    g = FactorGraph()
    K, n = 5, 8
    g.add_variables(n, K)
    e = np.stack([rng.choice(n, 2, replace=False) for _ in range(20)])
    fac = rng.integers(0, 20, size=30)
    st = rng.integers(0, K, size=(30, 2))
    keep = np.unique(fac * K * K + st[:, 0] * K + st[:, 1], return_index=True)[1]
    g.add_sparse_pairwise(e, rng.normal(size=20), st[keep], rng.normal(size=len(keep)) * 3,
                          factor=fac[keep])
    c = g.compile()
    (grp,) = c.compact
    dense = grp.dense(K)
    rows = np.arange(len(grp))
    pre = rng.normal(size=(len(rows), K))
    np.testing.assert_allclose(grp.messages(pre, rows), (pre[:, :, None] + dense).min(1))
    np.testing.assert_allclose(grp.messages(pre, rows, transpose=True),
                               (pre[:, :, None] + dense.transpose(0, 2, 1)).min(1))
    x = rng.integers(0, K, size=len(rows))
    np.testing.assert_allclose(grp.rows(K, rows, x, 0), dense[rows, :, x])
    np.testing.assert_allclose(grp.rows(K, rows, x, 1), dense[rows, x, :])


def test_pair_rows_match_dense_view():
    g, _ = compact_graph(3, n=7)
    c = g.compile()
    rng = np.random.default_rng(0)
    rows = np.arange(len(c.edges))
    other = rng.integers(0, 2, size=len(rows))
    P = c.pairwise
    m = c._pair_mask(rows)
    np.testing.assert_allclose(c.pair_rows(rows, other, 0) * m[rows, :, other],
                               P[rows, :, other])
    np.testing.assert_allclose(c.pair_rows(rows, other, 1) * m[rows, other, :],
                               P[rows, other, :])


def test_uai_export_writes_the_dense_equivalent(tmp_path):
    g, ref = compact_graph(5)
    path = tmp_path / "m.uai"
    write_uai(g, path)
    back = read_uai(path).compile()
    X = all_labelings(back.n_states)
    np.testing.assert_allclose(back.energy(X), ref.compile().energy(X), rtol=1e-9, atol=1e-9)
