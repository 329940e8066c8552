"""solvers.selection: the keep / drop branch and bound against brute force, and in the hybrid."""

import itertools

import numpy as np

import solvers
from factors import FactorGraph
from solvers.selection import selection_applies, selection_bnb


def _brute(u, e, t, hv):
    m = len(u)
    best = np.inf
    for bits in itertools.product([0, 1], repeat=m):
        y = np.array(bits)
        if len(hv) and np.any(y[hv[:, 0]] & y[hv[:, 1]]):
            continue
        v = u[np.arange(m), y].sum()
        if len(e):
            v += t[np.arange(len(e)), y[e[:, 0]], y[e[:, 1]]].sum()
        best = min(best, v)
    return best


def _random(rng, m):
    pairs = np.array([(i, j) for i in range(m) for j in range(i + 1, m)]).reshape(-1, 2)
    e = pairs[rng.random(len(pairs)) < 0.6]
    t = rng.normal(0.0, 1.0, (len(e), 2, 2)) * rng.choice([0.2, 1.0, 3.0])
    hv = pairs[rng.random(len(pairs)) < 0.2]
    return rng.normal(0.0, 2.0, (m, 2)), e, t, hv, np.ones_like(hv)


def test_selection_bnb_is_exact_against_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(150):
        m = int(rng.integers(2, 10))
        u, e, t, hv, hs = _random(rng, m)
        x, val, proven, nodes = selection_bnb(u, e, t, hv, hs)
        assert proven and nodes >= 1
        assert not (len(hv) and np.any(x[hv[:, 0]] & x[hv[:, 1]]))
        ev = u[np.arange(m), x].sum() + (t[np.arange(len(e)), x[e[:, 0]], x[e[:, 1]]].sum() if len(e) else 0.0)
        assert abs(ev - val) < 1e-9
        assert abs(val - _brute(u, e, t, hv)) < 1e-9


def test_selection_node_limit_is_a_work_limit():
    rng = np.random.default_rng(3)
    u, e, t, hv, hs = _random(rng, 14)
    u[:, 1] -= 3.0  # many candidates worth keeping: a real search
    a = selection_bnb(u, e, t, hv, hs, node_limit=5)
    b = selection_bnb(u, e, t, hv, hs, node_limit=5)
    assert not a[2] and a[3] == b[3] and np.array_equal(a[0], b[0]) and a[1] == b[1]


def test_selection_applies_only_to_exclusion_selections():
    rng = np.random.default_rng(1)
    u, e, t, hv, hs = _random(rng, 6)
    t[:, 1, 1] = np.abs(t[:, 1, 1]) + np.abs(t[:, 1, 0]) + np.abs(t[:, 0, 1]) + np.abs(t[:, 0, 0])
    assert selection_applies(u, e, t, hv, hs, min_density=0.0)
    assert not selection_applies(u, e, t, hv, hs, min_density=1.01)
    hs2 = hs.copy()
    if len(hs2):
        hs2[0] = [0, 1]
        assert not selection_applies(u, e, t, hv, hs2, min_density=0.0)
    assert not selection_applies(u, e, -t, hv, hs, max_negative=0.0, min_density=0.0)


def test_hybrid_proves_a_dense_selection_with_it():
    # a dense keep / drop graph: every pair a both-kept cost or an exclusion (too wide to
    # eliminate), the shape of crowded images' round 1
    rng = np.random.default_rng(5)
    n = 40
    g = FactorGraph()
    v = g.add_variables(n, 2)
    g.add_unaries(v, np.stack([np.zeros(n), rng.uniform(-4.0, -0.5, n)], axis=1))
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    hard = rng.random(len(pairs)) < 0.25  # every pair linked: density 1
    t = np.zeros((int((~hard).sum()), 2, 2))
    t[:, 1, 1] = rng.uniform(0.5, 2.0, len(t))
    g.add_pairwise(pairs[~hard], t)
    g.add_exclusions(pairs[hard], np.ones((int(hard.sum()), 2), np.int64))
    r = solvers.solve(g, "hybrid")
    ref = solvers.solve(g, "cpsat")
    assert r.status == solvers.Status.OPTIMAL
    assert r.info["methods"].get("selection", 0) >= 1
    assert abs(r.energy - ref.energy) <= 1e-4 * (1 + abs(ref.energy))
    off = solvers.solve(g, "hybrid", selection_nodes=0)
    assert "selection" not in off.info["methods"] and abs(off.energy - r.energy) < 1e-4
