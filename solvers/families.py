"""Seeded instance generators for tests, benchmarks and solver studies.

- :func:`chairs`: the random-geometric selection family of the solver study (issue 4): N
  candidates uniform in a square of side ``sqrt(N)`` (unit density), binary keep/drop
  variables, keep cost ``U_i ~ Normal(0, sd=2)`` (drop costs 0), and for every pair closer
  than 1.5 a both-kept cost ``Uniform(+5, +20)`` when closer than 0.4 (duplicates) and
  ``Uniform(-3, +3)`` otherwise, so about half of the pair terms are non-submodular.
  ``hard_duplicates=True`` turns the duplicate terms into mutual exclusions.
- :func:`random_graph`: sparse random graphs, binary or multi-state, submodular or not,
  optionally with higher-order tables and hard constraints.

Both are deterministic functions of their arguments (NumPy ``default_rng(seed)``; the draw
order is fixed and documented in each function).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from factors import FactorGraph

__all__ = [
    "FAMILIES",
    "GeometricInstance",
    "chairs",
    "chairs_instance",
    "make",
    "random_graph",
    "third_order",
]


@dataclass(frozen=True)
class GeometricInstance:
    """A :func:`chairs` instance with its geometry (positions [N, 2], pairs [P, 2], costs [P])."""

    graph: FactorGraph
    positions: np.ndarray
    unary: np.ndarray
    pairs: np.ndarray
    pair_costs: np.ndarray
    duplicate: np.ndarray  # bool [P]: closer than dup_radius
    seed: int


def chairs_instance(
    n: int,
    seed: int = 0,
    *,
    hard_duplicates: bool = False,
    radius: float = 1.5,
    dup_radius: float = 0.4,
    unary_sd: float = 2.0,
    dup_cost: tuple[float, float] = (5.0, 20.0),
    mixed_cost: tuple[float, float] = (-3.0, 3.0),
) -> GeometricInstance:
    """The chairs family with its geometry; see :func:`chairs`."""
    n = int(n)
    if n < 1:
        raise ValueError(f"chairs: n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    side = np.sqrt(n)
    # draw order (fixed): positions, keep costs, duplicate costs, mixed costs
    pos = rng.uniform(0.0, side, size=(n, 2))
    u = rng.normal(0.0, unary_sd, size=n)
    pairs = cKDTree(pos).query_pairs(radius, output_type="ndarray").astype(np.int64)
    if len(pairs):
        pairs = np.sort(pairs, axis=1)
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    d = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1) if len(pairs) else np.zeros(0)
    dup_c = rng.uniform(*dup_cost, size=len(pairs))
    mix_c = rng.uniform(*mixed_cost, size=len(pairs))
    dup = d < dup_radius
    cost = np.where(dup, dup_c, mix_c)
    g = FactorGraph()
    v = g.add_variables(n, 2)
    g.add_unaries(v, np.stack([np.zeros(n), u], axis=1))
    soft = ~dup if hard_duplicates else np.ones(len(pairs), bool)
    tables = np.zeros((int(soft.sum()), 2, 2))
    tables[:, 1, 1] = cost[soft]
    g.add_pairwise(pairs[soft], tables)
    if hard_duplicates and dup.any():
        g.add_exclusions(pairs[dup])
    return GeometricInstance(g, pos, u, pairs, cost, dup, int(seed))


def chairs(n: int, seed: int = 0, *, hard_duplicates: bool = False, **kw) -> FactorGraph:
    """The chair-selection-shaped family (random geometric, non-submodular), a FactorGraph.

    Parameters
    ----------
    n : int
        Number of candidates (binary variables; state 1 = keep).
    seed : int
    hard_duplicates : bool
        Pairs closer than 0.4 become mutual exclusions (not both kept) instead of costs.
    **kw
        ``radius`` (1.5), ``dup_radius`` (0.4), ``unary_sd`` (2.0), ``dup_cost`` ((5, 20)),
        ``mixed_cost`` ((-3, 3)).

    Examples
    --------
    >>> g = chairs(100, seed=1)
    >>> g.n_variables, len(g.compile().edges) > 200
    (100, True)
    """
    return chairs_instance(n, seed, hard_duplicates=hard_duplicates, **kw).graph


def random_graph(
    n: int,
    seed: int = 0,
    *,
    n_states: int | tuple[int, int] = 2,
    degree: float = 3.0,
    submodular: bool = False,
    scale: float = 1.0,
    n_higher: int = 0,
    higher_arity: int = 3,
    n_forbidden: int = 0,
    n_at_most_one: int = 0,
    n_exclusions: int = 0,
) -> FactorGraph:
    """A sparse random factor graph.

    Parameters
    ----------
    n : int
        Variables.
    seed : int
    n_states : int or (low, high)
        States per variable, fixed or drawn uniformly from ``low..high`` inclusive.
    degree : float
        Mean number of pairwise factors per variable (edges drawn uniformly, duplicates and
        self-pairs dropped).
    submodular : bool
        Binary pairwise tables made submodular (``P00 + P11 <= P01 + P10``); only meaningful
        when all variables are binary.
    scale : float
        Standard deviation of the table entries.
    n_higher, higher_arity : int
        Number and arity of higher-order tables.
    n_forbidden, n_at_most_one, n_exclusions : int
        Hard constraints: forbidden random pair assignments, at-most-one over 3 random
        literals, mutual exclusions of state-1 literals (state 0 where a variable has one).

    Notes
    -----
    Draw order: states, unaries, edges, pair tables, higher-order scopes and tables, forbidden,
    at-most-one, exclusions.
    """
    rng = np.random.default_rng(seed)
    if isinstance(n_states, (tuple, list)):
        ns = rng.integers(n_states[0], n_states[1] + 1, size=n)
    else:
        ns = np.full(n, int(n_states))
    g = FactorGraph()
    v = g.add_variables(n, ns)
    unary = rng.normal(0.0, scale, size=(n, int(ns.max()) if n else 1))
    for k in np.unique(ns):
        sel = np.flatnonzero(ns == k)
        g.add_unaries(v[sel], unary[sel, :k])
    m = int(round(degree * n / 2))
    if n >= 2 and m:
        e = rng.integers(0, n, size=(m, 2))
        e = e[e[:, 0] != e[:, 1]]
        e = np.unique(np.sort(e, axis=1), axis=0)
        K = int(ns.max())
        t = rng.normal(0.0, scale, size=(len(e), K, K))
        if submodular:
            w = t[:, 0, 0] + t[:, 1, 1] - t[:, 0, 1] - t[:, 1, 0]
            t[:, 1, 1] -= np.maximum(w, 0.0)
        shape = ns[e]
        for ki, kj in np.unique(shape, axis=0):
            sel = np.flatnonzero((shape[:, 0] == ki) & (shape[:, 1] == kj))
            g.add_pairwise(e[sel], t[sel, :ki, :kj])
    for _ in range(n_higher):
        if n < higher_arity:
            break
        sc = rng.choice(n, higher_arity, replace=False)
        g.add_factor(sc, rng.normal(0.0, scale, size=tuple(int(k) for k in ns[sc])))
    for _ in range(n_forbidden):
        if n < 2:
            break
        sc = rng.choice(n, 2, replace=False)
        g.add_forbidden(sc, [[int(rng.integers(ns[s])) for s in sc]])
    for _ in range(n_at_most_one):
        if n < 3:
            break
        sc = rng.choice(n, 3, replace=False)
        g.add_at_most_one(sc, [int(rng.integers(ns[s])) for s in sc])
    for _ in range(n_exclusions):
        if n < 2:
            break
        sc = rng.choice(n, 2, replace=False)
        g.add_exclusions([sc], [min(1, int(ns[s]) - 1) for s in sc])
    return g


def third_order(
    n: int,
    seed: int = 0,
    *,
    n_states: int = 7,
    degree: float = 2.0,
    triples_per_variable: float = 1.0,
    scale: float = 1.0,
) -> FactorGraph:
    """A random multi-label third-order graph: unaries, pairs and ternary tables.

    ``n`` variables of ``n_states`` labels; ``round(degree * n / 2)`` random pairs and
    ``round(triples_per_variable * n)`` random triples (distinct variables), every table entry
    drawn from ``N(0, scale)``. The time-limit benchmark of issue 15 uses ``third_order(800)``
    (800 variables, 7 labels, seed 0).

    Examples
    --------
    >>> g = third_order(50, 0).compile()
    >>> g.n_variables, g.max_states, g.max_arity
    (50, 7, 3)
    """
    rng = np.random.default_rng(seed)
    K = int(n_states)
    g = FactorGraph()
    v = g.add_variables(n, K)
    g.add_unaries(v, rng.normal(0.0, scale, size=(n, K)))
    m = int(round(degree * n / 2))
    if n >= 2 and m:
        e = rng.integers(0, n, size=(m, 2))
        e = np.unique(np.sort(e[e[:, 0] != e[:, 1]], axis=1), axis=0)
        g.add_pairwise(e, rng.normal(0.0, scale, size=(len(e), K, K)))
    t = int(round(triples_per_variable * n))
    if n >= 3 and t:
        # three distinct variables per triple: a random permutation prefix per row
        sc = np.argsort(rng.random((t, n)), axis=1)[:, :3]
        g.add_factors(sc, rng.normal(0.0, scale, size=(t, K, K, K)))
    return g


#: Family name -> ``f(size, seed, **kw) -> FactorGraph``.
FAMILIES = {"chairs": chairs, "random": random_graph, "third_order": third_order}


def make(family: str, size: int, seed: int = 0, **kw) -> FactorGraph:
    """Instance ``size`` of a named family (``"chairs"``, ``"random"`` or ``"third_order"``)."""
    try:
        f = FAMILIES[family]
    except KeyError:
        raise KeyError(f"unknown family {family!r}; known: {sorted(FAMILIES)}") from None
    return f(size, seed, **kw)
