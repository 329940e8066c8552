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
    "STUDY_SIZES",
    "chairs",
    "chairs_instance",
    "make",
    "pedigree",
    "potts_grid",
    "protein",
    "random_graph",
    "surface_labelling",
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


def _delaunay(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(edges [E, 2] sorted, triangles [T, 3] sorted)`` of the Delaunay triangulation."""
    from scipy.spatial import Delaunay

    tri = np.sort(Delaunay(pos).simplices.astype(np.int64), axis=1)
    tri = np.unique(tri, axis=0)
    e = np.concatenate([tri[:, [0, 1]], tri[:, [0, 2]], tri[:, [1, 2]]])
    e = np.unique(e, axis=0)
    return e, tri


def surface_labelling(
    n: int,
    seed: int = 0,
    *,
    n_labels: int = 7,
    regions: float = 25.0,
    noise: float = 1.2,
    potts: float = 0.6,
    triple: float = 0.5,
) -> FactorGraph:
    """Multi-label higher-order surface labelling, shaped like OpenGM's ``geo-surf-7``.

    ``n`` superpixels uniform in a square, adjacency and triples from their Delaunay
    triangulation (about ``3n`` edges and ``2n`` triangles). A hidden labeling is piecewise
    constant on ``n / regions`` Voronoi regions of ``n_labels`` labels; the unaries are the
    negative log-probabilities of a noisy classifier (softmax of ``N(0, noise)`` scores plus 1
    on the hidden label), so they are >= 0 and the unary argmin is wrong on many superpixels.
    Every edge has a Potts term ``w [x_i != x_j]`` with ``w ~ potts * Uniform(0.5, 1.5)``;
    every triangle a dense third-order table ``v * (d(x) - 1 + C[x])`` with ``d`` the number
    of distinct labels, ``C`` one instance-wide label-compatibility tensor (``Uniform(0, 1)``,
    0 on the diagonal) and ``v ~ triple * Uniform(0.5, 1.5)``. All energies are >= 0.

    Draw order: positions, region centres, region labels, scores, Potts weights, ``C``,
    triangle weights.

    Examples
    --------
    >>> g = surface_labelling(200, 0).compile()
    >>> g.n_variables, g.max_states, g.max_arity
    (200, 7, 3)
    """
    n, K = int(n), int(n_labels)
    if n < 3:
        raise ValueError(f"surface_labelling: n must be >= 3, got {n}")
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, 1.0, size=(n, 2))
    nc = max(1, int(round(n / regions)))
    centres = rng.uniform(0.0, 1.0, size=(nc, 2))
    clab = rng.integers(0, K, size=nc)
    truth = clab[cKDTree(centres).query(pos)[1]]
    scores = rng.normal(0.0, noise, size=(n, K))
    scores[np.arange(n), truth] += 1.0
    logp = scores - scores.max(axis=1, keepdims=True)
    logp -= np.log(np.exp(logp).sum(axis=1, keepdims=True))
    e, tri = _delaunay(pos)
    g = FactorGraph()
    v = g.add_variables(n, K)
    g.add_unaries(v, -logp)
    w = potts * rng.uniform(0.5, 1.5, size=len(e))
    g.add_pairwise(e, w[:, None, None] * (1.0 - np.eye(K))[None])
    C = rng.uniform(0.0, 1.0, size=(K, K, K))
    a, b, c = np.meshgrid(np.arange(K), np.arange(K), np.arange(K), indexing="ij")
    distinct = 1 + (a != b) + ((c != a) & (c != b))
    C[(a == b) & (b == c)] = 0.0
    base = distinct - 1.0 + C
    vt = triple * rng.uniform(0.5, 1.5, size=len(tri))
    g.add_factors(tri, vt[:, None, None, None] * base[None])
    return g


def potts_grid(
    n: int,
    seed: int = 0,
    *,
    n_labels: int = 5,
    weight: float = 1.0,
    unary_scale: float = 1.0,
) -> FactorGraph:
    """A 4-connected Potts grid of about ``n`` pixels (side ``round(sqrt(n))``), like OpenGM's
    colour segmentation / inpainting models.

    Unaries ``|N(0, unary_scale)|`` (>= 0), Potts weights ``weight * Uniform(0.2, 1.8)``.
    Draw order: unaries, weights.

    Examples
    --------
    >>> potts_grid(100, 0).compile().n_variables
    100
    """
    side = max(1, int(round(np.sqrt(int(n)))))
    rng = np.random.default_rng(seed)
    N, K = side * side, int(n_labels)
    idx = np.arange(N).reshape(side, side)
    e = np.concatenate([
        np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
        np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], 1),
    ]).astype(np.int64)
    e = e[np.lexsort((e[:, 1], e[:, 0]))]
    g = FactorGraph()
    v = g.add_variables(N, K)
    g.add_unaries(v, np.abs(rng.normal(0.0, unary_scale, size=(N, K))))
    w = weight * rng.uniform(0.2, 1.8, size=len(e))
    g.add_pairwise(e, w[:, None, None] * (1.0 - np.eye(K))[None])
    return g


#: Mendelian transmission P(child | father, mother) over genotypes (0 AA, 1 Aa, 2 aa).
def _mendel() -> np.ndarray:
    gam = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])  # P(transmitted allele a | genotype)
    t = np.zeros((3, 3, 3))
    for f in range(3):
        for m in range(3):
            for af in range(2):
                for am in range(2):
                    t[f, m, af + am] += gam[f, af] * gam[m, am]
    return t.transpose(2, 0, 1)  # [child, father, mother]


def pedigree(
    n: int,
    seed: int = 0,
    *,
    founders: float = 0.3,
    generations: int = 6,
    typed: float = 0.25,
    phenotyped: float = 0.5,
) -> FactorGraph:
    """A pedigree-style Bayesian network (UAI competition's ``pedigree*`` class): MPE of the
    genotypes given evidence, with zeros (hard constraints) in the tables.

    ``n`` individuals with 3 genotype states (AA, Aa, aa) in ``generations`` generations; a
    fraction ``founders`` (married-in, at least the first generation) has no parents and a
    Hardy-Weinberg prior (allele frequency ``Uniform(0.1, 0.5)``); every other individual has a
    father and a mother from the previous generation and the Mendelian table
    ``P(child | father, mother)`` (arity 3, zeros forbidden). A hidden genotype assignment is
    sampled forward; a fraction ``typed`` of individuals has it observed (the other states
    forbidden: zeros), a fraction ``phenotyped`` has an observed phenotype (penetrance 0.1,
    0.5, 0.9 of being affected). Energies are ``-ln P``, so the optimum is the MPE and the
    model is feasible by construction.

    Draw order: allele frequency, generation of each individual, founder flags, parents,
    hidden genotypes, typed flags, phenotype flags, phenotypes.

    Examples
    --------
    >>> g = pedigree(300, 0).compile()
    >>> g.n_variables, g.max_states, g.max_arity
    (300, 3, 3)
    """
    n = int(n)
    if n < 3:
        raise ValueError(f"pedigree: n must be >= 3, got {n}")
    rng = np.random.default_rng(seed)
    q = rng.uniform(0.1, 0.5)
    prior = np.array([(1 - q) ** 2, 2 * q * (1 - q), q * q])
    gen = np.sort(rng.integers(0, generations, size=n))
    gen[: max(2, n // (2 * generations))] = 0
    gen = np.sort(gen)
    is_founder = (rng.random(n) < founders) | (gen == 0)
    parents = np.full((n, 2), -1, np.int64)
    draws = rng.random((n, 2))
    for i in np.flatnonzero(~is_founder):
        pool = np.flatnonzero(gen == gen[i] - 1)
        if len(pool) < 2:
            is_founder[i] = True
            continue
        half = len(pool) // 2
        fa = pool[int(draws[i, 0] * half)]  # fathers: first half of the generation
        mo = pool[half + int(draws[i, 1] * (len(pool) - half))]
        parents[i] = (fa, mo)
    T = _mendel()
    truth = np.zeros(n, np.int64)
    u = rng.random(n)
    for i in range(n):
        p = prior if is_founder[i] else T[:, truth[parents[i, 0]], truth[parents[i, 1]]]
        truth[i] = min(int(np.searchsorted(np.cumsum(p), u[i] * p.sum())), 2)
    is_typed = rng.random(n) < typed
    is_pheno = rng.random(n) < phenotyped
    pen = np.array([0.1, 0.5, 0.9])
    affected = rng.random(n) < pen[truth]
    g = FactorGraph()
    v = g.add_variables(n, 3)
    un = np.zeros((n, 3))
    un[is_founder] -= np.log(prior)[None]
    pp = np.where(affected[:, None], pen[None], 1.0 - pen[None])
    un[is_pheno] -= np.log(pp[is_pheno])
    g.add_unaries(v, un)
    kids = np.flatnonzero(~is_founder)
    if len(kids):
        scopes = np.stack([kids, parents[kids, 0], parents[kids, 1]], 1)
        with np.errstate(divide="ignore"):
            e = -np.log(T)
        zero = ~np.isfinite(e)
        e[zero] = 0.0
        g.add_factors(scopes, np.broadcast_to(e, (len(kids), 3, 3, 3)))
        za = np.argwhere(zero)  # [z, 3] forbidden (child, father, mother) states
        fs = np.repeat(scopes, len(za), axis=0)
        fa = np.tile(za, (len(kids), 1))
        g.add_forbidden_batch(fs, fa)
    ty = np.flatnonzero(is_typed)
    if len(ty):
        other = np.array([[s for s in range(3) if s != t] for t in truth[ty]])
        g.add_forbidden_batch(np.repeat(ty, 2)[:, None], other.reshape(-1, 1))
    return g


def protein(
    n: int,
    seed: int = 0,
    *,
    n_states: tuple[int, int] = (2, 12),
    cutoff: float = 2.2,
    clash: float = 0.15,
) -> FactorGraph:
    """Protein-folding-like dense multi-label models (OpenGM's ``protein-folding``: side-chain
    rotamers of residues on a backbone, pairwise interaction of every pair of residues within
    a cutoff).

    ``n`` residues on a 3-D random walk (unit steps), ``Uniform(n_states)`` rotamers each,
    every pair closer than ``cutoff`` interacting (dense: ~20 neighbours per residue), pair
    energies ``N(0, 0.5)`` plus a clash penalty ``Uniform(5, 10)`` on a fraction ``clash`` of
    the rotamer pairs; unaries ``N(0, 1)``.

    Draw order: steps, rotamer counts, unaries, tables, clash masks, clash sizes.

    Examples
    --------
    >>> g = protein(40, 0).compile()
    >>> g.n_variables, g.max_arity
    (40, 2)
    """
    n = int(n)
    rng = np.random.default_rng(seed)
    steps = rng.normal(size=(n, 3))
    steps /= np.linalg.norm(steps, axis=1, keepdims=True)
    pos = np.cumsum(steps, axis=0) * 0.8
    ns = rng.integers(n_states[0], n_states[1] + 1, size=n)
    K = int(ns.max())
    un = rng.normal(0.0, 1.0, size=(n, K))
    pairs = cKDTree(pos).query_pairs(cutoff, output_type="ndarray").astype(np.int64)
    pairs = np.sort(pairs, axis=1) if len(pairs) else np.zeros((0, 2), np.int64)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))] if len(pairs) else pairs
    t = rng.normal(0.0, 0.5, size=(len(pairs), K, K))
    mask = rng.random((len(pairs), K, K)) < clash
    t += mask * rng.uniform(5.0, 10.0, size=(len(pairs), K, K))
    g = FactorGraph()
    v = g.add_variables(n, ns)
    for k in np.unique(ns):
        sel = np.flatnonzero(ns == k)
        g.add_unaries(v[sel], un[sel, :k])
    if len(pairs):
        shape = ns[pairs]
        for ki, kj in np.unique(shape, axis=0):
            sel = np.flatnonzero((shape[:, 0] == ki) & (shape[:, 1] == kj))
            g.add_pairwise(pairs[sel], t[sel, :ki, :kj])
    return g


#: Family name -> ``f(size, seed, **kw) -> FactorGraph``.
FAMILIES = {
    "chairs": chairs,
    "random": random_graph,
    "third_order": third_order,
    "surface": surface_labelling,
    "pedigree": pedigree,
    "potts": potts_grid,
    "protein": protein,
}


#: Three sizes per family for studies (``solvers.study`` uses them when no sizes are given):
#: small enough that the exact solvers finish most in seconds, large enough to separate them.
STUDY_SIZES = {
    "chairs": (100, 300, 1000),
    "random": (10, 30, 100),
    "third_order": (20, 50, 100),
    "surface": (60, 120, 200),
    "pedigree": (100, 300, 1000),
    "potts": (100, 400, 900),
    "protein": (20, 40, 60),
}


def make(family: str, size: int, seed: int = 0, **kw) -> FactorGraph:
    """Instance ``size`` of a named family (a key of :data:`FAMILIES`)."""
    try:
        f = FAMILIES[family]
    except KeyError:
        raise KeyError(f"unknown family {family!r}; known: {sorted(FAMILIES)}") from None
    return f(size, seed, **kw)
