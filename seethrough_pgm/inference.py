"""Stage (iii) of SeeThrough: candidates -> a binary factor graph -> MAP -> iterate.

Each candidate (one fitted template placement) is a binary variable ``gamma_i`` of a
:class:`factors.FactorGraph`; the energy minimised is the paper's
``L_graph = sum_i gamma_i U_i + sum_ij gamma_i gamma_j P_ij`` plus hard exclusions.

Unary (paper Eq. U_i). ``U_i = w_unary * -logit(x_i) + unary_bias`` with
``x_i = |n (.) m|_F / |n (.) n|_F``: ``m`` the detector's maps of the candidate's class, ``n``
the candidate's own maps made by :func:`seethrough_pgm.keypoints.keypoint_maps` at its projected
keypoints (one Gaussian per channel, sigma = the detector's training sigma), norms over all
channels. Each channel of ``n`` is a single Gaussian, so the sums are taken on a window of
half-width ``ceil(3 sigma)`` map pixels around each projected keypoint (never a full map per
candidate); pixels outside the map count in neither norm. Mapping rule: ``x`` is not bounded by
1 (it exceeds 1 where the maps are wider or stronger than ``n``), so it is clipped to
``[eps_unary, 1 - eps_unary]`` before the logit; how often clipping fires (either side) is
reported in the statistics. ``x_i`` (clipped) is also the object's ``score``.

Pairwise (paper Eq. P_ij). For candidate pairs of classes with a pair prior whose floor
distance is below ``delta_r``: ``P_ij = w_pair * -logit(q_ij)``, added with
``factors.add_density_pairwise`` (the density-based pairwise factor). Mapping rule: with
``g_ij = density / peak density`` of the pair's relative pose (so g = 1 at the most likely
relative pose), ``q_ij = g_ij / (g_ij + pair_neutral)``, clipped to ``[eps_pair, 1 - eps_pair]``.
Then ``-logit(q) = log(pair_neutral) - log(g)``: a log-likelihood ratio against a neutral
relative density ``pair_neutral``. With the default ``pair_neutral = 1`` the pairwise term is a
pure penalty, 0 at the prior's mode and ``-log g`` elsewhere (the paper: pairwise costs prune,
they do not propose); clipping caps the penalty of implausible pairs at ``log(1/eps_pair)``.

Exclusions. Two candidates of one class whose 3D boxes overlap by more than
``exclusion_overlap`` of the smaller box (0: any intersection) cannot both be selected (a hard
constraint). Across classes only with ``exclusion_cross_class``.

Iterations (paper: refined fitting and refined selection). Round 1 solves the graph over all
candidates. Each later round (up to ``iterations``) first re-fits every unselected candidate
with the max-mixture prior against the selected objects within ``delta_r`` (the candidate
stage's refit entry point), then solves a graph over the unselected candidates only: selected
objects are fixed; candidates overlapping them are dropped (the exclusion with a fixed 1);
their influence on a candidate i is the extra unary
``w_context * -sum_k logit(q(o_i, o*_k) ** beta)`` over the fixed ``o*_k`` within ``delta_r``
(q as for the pairwise term; with beta < 1, q ** beta moves toward 1, turning plausible
neighbours of selected objects into rewards)
(no pairwise factors to them as well, which would count them twice); the new candidates keep
their pairwise factors among themselves. Stop when a round selects nothing new.

Ablations: ``pairwise=False`` drops every use of the prior (pairwise factors, context unaries,
prior refit); ``iterations=1`` stops after round 1.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from seethrough_pgm.config import InferenceConfig
from seethrough_pgm.evaluation.boxes import box_from_points, overlap_fraction

__all__ = [
    "CandidateBlock",
    "InferenceResult",
    "PairDensity",
    "RoundGraph",
    "build_graph",
    "clip_unit",
    "infer",
    "neg_logit",
    "pair_energies",
    "unary_ratios",
]


def neg_logit(x: np.ndarray) -> np.ndarray:
    """``-logit(x) = log((1 - x) / x)`` for x in (0, 1)."""
    x = np.asarray(x, float)
    return np.log1p(-x) - np.log(x)


def clip_unit(x: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Clip to ``[eps, 1 - eps]``; returns the clipped values and where clipping fired.

    NaN (no information) is treated as 0 and counted as clipped.
    """
    x = np.nan_to_num(np.asarray(x, float), nan=0.0)
    c = np.clip(x, eps, 1.0 - eps)
    return c, c != x


class PairDensity(Protocol):
    """What inference needs from a pair prior (the candidate stage's ``PairPrior`` adapts to it).

    ``log_ratio(poses_a [P, 4], poses_b [P, 4])`` returns ``log(g / g_peak)`` for each pair
    (unordered: symmetric in a and b), poses ``(x, z, theta, s)``.
    """

    def log_ratio(self, poses_a: np.ndarray, poses_b: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class CandidateBlock:
    """Candidates of one class as arrays (one row per candidate).

    Attributes
    ----------
    cls : str
        Class name.
    poses : array [n, 4]
        ``(x, z, theta, s)``.
    shapes : array [n, k]
        Template shape parameters.
    keypoints : array [n, K, 3]
        Fitted template keypoints in world coordinates.
    losses : array [n]
        Fitting loss L (lower is better).
    boxes : array [n, 7] or None
        Ground-aligned 3D boxes; default: tight around the keypoints, down to the floor.
    source : Any
        The candidate stage's own object, for refitting.
    """

    cls: str
    poses: np.ndarray
    shapes: np.ndarray
    keypoints: np.ndarray
    losses: np.ndarray
    boxes: np.ndarray | None = None
    source: Any = None

    def __post_init__(self) -> None:
        P = np.asarray(self.poses, float).reshape(-1, 4)
        n = len(P)
        S = np.asarray(self.shapes, float)
        S = S.reshape(n, S.shape[-1] if S.ndim == 2 else -1) if n else S.reshape(0, S.shape[-1] if S.ndim == 2 else 0)
        Kp = np.asarray(self.keypoints, float)
        if Kp.ndim != 3 or Kp.shape[0] != n or Kp.shape[2] != 3:
            raise ValueError(f"{self.cls}: keypoints must have shape [{n}, K, 3], got {Kp.shape}")
        L = np.asarray(self.losses, float).reshape(-1)
        if len(L) != n:
            raise ValueError(f"{self.cls}: {len(L)} losses for {n} candidates")
        B = self.boxes
        B = box_from_points(Kp, P[:, 2]) if B is None else np.asarray(B, float).reshape(n, 7)
        for name, v in (("poses", P), ("shapes", S), ("keypoints", Kp), ("losses", L), ("boxes", B)):
            object.__setattr__(self, name, v)

    def __len__(self) -> int:
        return len(self.poses)

    def take(self, idx: np.ndarray) -> CandidateBlock:
        idx = np.asarray(idx, int)
        src = self.source
        if src is not None and hasattr(src, "take"):
            src = src.take(idx)
        elif src is not None and hasattr(src, "select"):
            src = src.select(idx)
        return CandidateBlock(self.cls, self.poses[idx], self.shapes[idx], self.keypoints[idx],
                              self.losses[idx], self.boxes[idx], src)

    @staticmethod
    def concat(blocks: Sequence[CandidateBlock]) -> CandidateBlock:
        if not blocks:
            raise ValueError("concat needs at least one block")
        srcs = [b.source for b in blocks]
        src = None
        if all(x is not None for x in srcs) and hasattr(type(srcs[0]), "concatenate"):
            src = type(srcs[0]).concatenate(srcs)  # e.g. candidates.Candidates
        return CandidateBlock(
            blocks[0].cls, np.concatenate([b.poses for b in blocks]),
            np.concatenate([b.shapes for b in blocks]),
            np.concatenate([b.keypoints for b in blocks]),
            np.concatenate([b.losses for b in blocks]),
            np.concatenate([b.boxes for b in blocks]), src)


# ------------------------------------------------------------------------------ unaries
def unary_ratios(uv: np.ndarray, heatmaps, sigma: float) -> np.ndarray:
    """``|n (.) m|_F / |n (.) n|_F`` per candidate, on windows around its keypoints.

    Parameters
    ----------
    uv : array [N, C, 2]
        Projected keypoints in image pixels, channel c of candidate i read from map c (NaN:
        absent, e.g. behind the camera).
    heatmaps : seethrough_pgm.keypoints.Heatmaps
        The detector's maps of this class, C channels in the same order.
    sigma : float
        Gaussian width of the candidate's own maps, in image pixels.

    Returns
    -------
    array [N]; 0 where no keypoint of the candidate falls on the map (then ``|n|`` is 0).
    """
    from seethrough_pgm.keypoints import keypoint_maps

    uv = np.asarray(uv, float)
    maps = heatmaps.maps
    C, h, w = maps.shape
    if uv.ndim != 3 or uv.shape[1:] != (C, 2):
        raise ValueError(f"uv must have shape [N, {C}, 2], got {uv.shape}")
    N = len(uv)
    if N == 0:
        return np.zeros(0)
    q = heatmaps.to_map(uv)  # [N, C, 2]
    s_map = heatmaps.sigma_to_map(sigma)
    r = int(math.ceil(3.0 * s_map))
    P = 2 * r + 1
    bad = ~np.isfinite(q).all(-1)
    q = np.where(bad[..., None], -1e6, q)
    # window origin (integer) so the point sits near the window's centre
    o = np.round(q).astype(np.int64) - r  # [N, C, 2]
    local = np.where(bad[..., None], np.nan, q - o)
    n = keypoint_maps(local, (P, P), s_map)  # [N, C, P, P]
    g = np.arange(P)
    xs = o[..., 0, None] + g  # [N, C, P]
    ys = o[..., 1, None] + g
    inx = (xs >= 0) & (xs < w)
    iny = (ys >= 0) & (ys < h)
    ch = np.arange(C)[None, :, None, None]
    m = maps[ch, np.clip(ys, 0, h - 1)[..., :, None], np.clip(xs, 0, w - 1)[..., None, :]]
    inside = (iny[..., :, None] & inx[..., None, :]) & ~bad[..., None, None]
    n = np.where(inside, n, 0.0).astype(np.float64)
    m = np.where(inside, m, 0.0).astype(np.float64)
    num = np.sqrt(np.sum((n * m) ** 2, axis=(1, 2, 3)))
    den = np.sqrt(np.sum(n ** 4, axis=(1, 2, 3)))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / den, 0.0)


# ------------------------------------------------------------------------------ pairs
def _pairs_within(pa: np.ndarray, pb: np.ndarray, delta_r: float, same: bool) -> np.ndarray:
    """Index pairs ``[E, 2]`` (rows of a, rows of b) with floor distance < delta_r."""
    if len(pa) == 0 or len(pb) == 0:
        return np.zeros((0, 2), np.int64)
    d = np.hypot(pa[:, None, 0] - pb[None, :, 0], pa[:, None, 1] - pb[None, :, 1])
    ok = d < delta_r
    if same:
        ok = np.triu(ok, 1)
    return np.argwhere(ok).astype(np.int64)


def pair_energies(density: PairDensity, poses_a: np.ndarray, poses_b: np.ndarray,
                  eps: float, beta: float = 1.0, neutral: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``-logit(clip(q) ** beta)``, ``q = g / (g + neutral)``, ``g = density / peak``, for
    paired rows; returns energies and where clipping fired."""
    if len(poses_a) == 0:
        return np.zeros(0), np.zeros(0, bool)
    lr = np.asarray(density.log_ratio(poses_a, poses_b), float)
    # q = g / (g + r) = sigmoid(lr - log r), computed stably
    q = 1.0 / (1.0 + np.exp(np.clip(np.log(neutral) - lr, -700, 700)))
    q, clipped = clip_unit(q, eps)
    return neg_logit(q ** beta), clipped


class _MappedDensity:
    """A "density" over pair features ``[pose_a, pose_b]`` (8 numbers) whose log value is
    ``log q``, ``q = g / (g + neutral)``: with ``log_peak = 0`` the density-based pairwise factor
    of ``factors`` then charges exactly ``-logit(clip(q))``."""

    def __init__(self, density: PairDensity, neutral: float) -> None:
        self.density, self.neutral = density, neutral

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, float)
        lr = np.asarray(self.density.log_ratio(X[:, :4], X[:, 4:]), float)
        return -np.logaddexp(0.0, np.log(self.neutral) - lr)  # log(1 / (1 + r / g))


def _density_key(priors: Mapping, a: str, b: str):
    for k in ((a, b), f"{a}-{b}", (b, a), f"{b}-{a}"):
        if k in priors:
            return priors[k]
    return None


# ------------------------------------------------------------------------------ graph
@dataclass
class GraphInfo:
    """What :func:`build_graph` built (variable v is candidate ``rows[v]`` of ``blocks``)."""

    unary: np.ndarray
    ratio: np.ndarray
    context: np.ndarray
    n_pairwise: int = 0
    n_exclusions: int = 0
    unary_clipped: int = 0
    pair_clipped: int = 0
    n_pair_terms: int = 0


def build_graph(
    blocks: Sequence[CandidateBlock],
    unaries: Sequence[np.ndarray],
    ratios: Sequence[np.ndarray],
    priors: Mapping,
    config: InferenceConfig,
    fixed: Sequence[CandidateBlock] = (),
    unary_clipped: int = 0,
):
    """The factor graph over the candidates of several classes.

    Parameters
    ----------
    blocks : sequence of CandidateBlock
        Candidates, one block per class; variables are numbered block after block.
    unaries : sequence of arrays
        ``w_unary * -logit(x) + unary_bias`` per candidate of each block.
    ratios : sequence of arrays
        Clipped ratios ``x`` (kept for the scores).
    priors : mapping
        ``(class_a, class_b)`` (or ``"a-b"``) -> :class:`PairDensity`.
    config : InferenceConfig
    fixed : sequence of CandidateBlock
        Objects selected in earlier rounds (context unaries only).

    Returns
    -------
    graph : factors.FactorGraph
    info : GraphInfo
    """
    from factors import FactorGraph, add_density_pairwise

    offs = np.cumsum([0] + [len(b) for b in blocks])
    n = int(offs[-1])
    graph = FactorGraph()
    graph.add_variables(n, 2)
    U = np.concatenate([np.asarray(u, float) for u in unaries]) if n else np.zeros(0)
    X = np.concatenate([np.asarray(r, float) for r in ratios]) if n else np.zeros(0)
    ctx = np.zeros(n)
    info = GraphInfo(unary=U, ratio=X, context=ctx, unary_clipped=int(unary_clipped))
    use_prior = config.pairwise
    # context unaries from fixed objects
    if use_prior and fixed:
        for bi, b in enumerate(blocks):
            for f in fixed:
                dens = _density_key(priors, b.cls, f.cls)
                if dens is None or len(f) == 0 or len(b) == 0:
                    continue
                e = _pairs_within(b.poses, f.poses, config.delta_r, same=False)
                E, cl = pair_energies(dens, b.poses[e[:, 0]], f.poses[e[:, 1]], config.eps_pair,
                                      config.beta, config.pair_neutral)
                np.add.at(ctx, offs[bi] + e[:, 0], config.w_context * E)
                info.pair_clipped += int(cl.sum())
                info.n_pair_terms += len(E)
    if n:
        graph.add_unaries(np.arange(n), np.stack([np.zeros(n), U + ctx], 1))
    # pairwise factors and exclusions
    for bi, a in enumerate(blocks):
        for bj in range(bi, len(blocks)):
            b = blocks[bj]
            same = bi == bj
            if use_prior:
                dens = _density_key(priors, a.cls, b.cls)
                if dens is not None:
                    e = _pairs_within(a.poses, b.poses, config.delta_r, same)
                    edges = np.stack([offs[bi] + e[:, 0], offs[bj] + e[:, 1]], 1)
                    rep = add_density_pairwise(
                        graph, edges, np.concatenate([a.poses[e[:, 0]], b.poses[e[:, 1]]], 1),
                        _MappedDensity(dens, config.pair_neutral), weight=config.w_pair,
                        log_peak=0.0, eps=config.eps_pair)
                    info.n_pairwise += len(edges)
                    info.pair_clipped += int(rep.n_clipped)
                    info.n_pair_terms += len(edges)
            if same or config.exclusion_cross_class:
                ex = _overlapping(a.boxes, b.boxes, config.exclusion_overlap, same)
                if len(ex):
                    graph.add_exclusions(np.stack([offs[bi] + ex[:, 0], offs[bj] + ex[:, 1]], 1))
                    info.n_exclusions += len(ex)
    return graph, info


def _overlapping(a: np.ndarray, b: np.ndarray, thr: float, same: bool) -> np.ndarray:
    if len(a) == 0 or len(b) == 0:
        return np.zeros((0, 2), np.int64)
    ov = overlap_fraction(a, b) > thr
    if same:
        ov = np.triu(ov, 1)
    return np.argwhere(ov).astype(np.int64)


# ------------------------------------------------------------------------------ rounds
@dataclass
class InferenceResult:
    """Selected candidates and how they were found.

    Attributes
    ----------
    selected : list of CandidateBlock
        One block per class (in the order of ``classes``): the selected objects.
    scores : list of arrays
        Clipped unary ratio of each selected object.
    energies : list of arrays
        Its unary energy with the context term.
    iteration : list of int arrays
        Round (1-based) that selected each object.
    stats : list of dict
        Per round: candidates, selected, pairwise factors, exclusions, clipping counts,
        solver status, stop reason, energy, bound, times.
    graphs : list of RoundGraph
        With ``infer(..., keep_graphs=True)``: the factor graph each round solved and which
        candidate each variable is; else empty.
    """

    classes: tuple[str, ...]
    selected: list
    scores: list
    energies: list
    iteration: list
    stats: list = field(default_factory=list)
    graphs: list = field(default_factory=list)

    def count(self) -> int:
        return int(sum(len(b) for b in self.selected))


@dataclass(frozen=True)
class RoundGraph:
    """The selection problem of one round.

    Attributes
    ----------
    iteration : int
        Round, 1-based.
    graph : factors.FactorGraph
        Binary variables, one per candidate (1: selected); what the solver minimised.
    classes : tuple of str
        Class of each variable.
    candidate_ids : int array [n]
        Each variable's row in the ``candidates`` block of its class passed to :func:`infer`.
    """

    iteration: int
    graph: Any
    classes: tuple
    candidate_ids: np.ndarray

    def sidecar(self) -> dict:
        """JSON-ready description of the variables (round, class and candidate id of each)."""
        return {"iteration": int(self.iteration), "variables": len(self.candidate_ids),
                "classes": list(self.classes),
                "candidate_ids": [int(i) for i in self.candidate_ids]}


def _drop_overlapping(remaining: dict, fixed: Sequence[CandidateBlock], config,
                      ids: dict | None = None) -> None:
    """Remove candidates whose box overlaps a fixed object's (same class, or any class with
    ``exclusion_cross_class``), in place (``ids``, the rows' candidate ids, alike)."""
    for c, b in remaining.items():
        fc = [f for f in fixed if (f.cls == c or config.exclusion_cross_class) and len(f)]
        if not fc or not len(b):
            continue
        boxes = np.concatenate([f.boxes for f in fc])
        ov = overlap_fraction(b.boxes, boxes) > config.exclusion_overlap
        keep = np.flatnonzero(~ov.any(1))
        remaining[c] = b.take(keep)
        if ids is not None:
            ids[c] = ids[c][keep]


RefitFn = Callable[[CandidateBlock, Sequence[CandidateBlock]], CandidateBlock]


def _unaries(block: CandidateBlock, heatmaps, camera, sigma: float, config):
    uv = camera.project(block.keypoints)  # [n, K, 2]
    x = unary_ratios(uv, heatmaps, sigma)
    xc, clipped = clip_unit(x, config.eps_unary)
    U = config.w_unary * neg_logit(xc) + config.unary_bias
    return U, xc, int(clipped.sum())


def _stop_reason(res) -> str | None:
    """Why the solver stopped (``completed``, ``time_limit``, ...), as a string."""
    r = getattr(res, "stop_reason", None)
    return None if r is None else str(getattr(r, "value", r))


def infer(
    candidates: Mapping[str, CandidateBlock],
    heatmaps: Mapping[str, Any],
    camera,
    priors: Mapping,
    config: InferenceConfig | None = None,
    sigma: float | Mapping[str, float] = 4.0,
    refit: RefitFn | Mapping[str, RefitFn] | None = None,
    keep_graphs: bool = False,
) -> InferenceResult:
    """Select objects among candidates, round after round (see the module docstring).

    Parameters
    ----------
    candidates : mapping class -> CandidateBlock
    heatmaps : mapping class -> Heatmaps
        The detector's maps of each class, channels in the class's keypoint order.
    camera : seethrough_pgm.camera.Camera
    priors : mapping (class_a, class_b) -> PairDensity
    config : InferenceConfig
    sigma : float or mapping class -> float
        Width of the candidates' own Gaussians (image pixels).
    refit : callable or mapping class -> callable, optional
        ``refit(unselected_block, fixed_blocks) -> block``: re-fit with the max-mixture prior
        against the fixed objects (same rows, new parameters). None: no refit.
    keep_graphs : bool
        Keep each round's factor graph in :attr:`InferenceResult.graphs`.

    Returns
    -------
    InferenceResult
    """
    import solvers

    config = config or InferenceConfig()
    if config.solver not in solvers.registered():
        raise ValueError(f"unknown solver {config.solver!r}; registered: {solvers.registered()}")
    classes = tuple(candidates)
    sig = {c: float(sigma[c] if isinstance(sigma, Mapping) else sigma) for c in classes}
    remaining = {c: candidates[c] for c in classes}
    ids = {c: np.arange(len(candidates[c])) for c in classes}
    if config.max_candidates:
        for c in classes:
            b = remaining[c]
            if len(b) > config.max_candidates:
                keep = np.argsort(b.losses, kind="stable")[: config.max_candidates]
                remaining[c] = b.take(keep)
                ids[c] = ids[c][keep]
    graphs = []
    sel_blocks: dict[str, list] = {c: [] for c in classes}
    sel_scores: dict[str, list] = {c: [] for c in classes}
    sel_en: dict[str, list] = {c: [] for c in classes}
    sel_it: dict[str, list] = {c: [] for c in classes}
    stats = []
    for it in range(1, config.iterations + 1):
        t0 = time.perf_counter()
        fixed = [CandidateBlock.concat(sel_blocks[c]) for c in classes if sel_blocks[c]]
        if it > 1:
            # drop candidates that overlap a fixed object (exclusion with a fixed 1)
            _drop_overlapping(remaining, fixed, config, ids)
            if config.pairwise and config.refit and refit is not None and fixed:
                for c in classes:
                    fn = refit.get(c) if isinstance(refit, Mapping) else refit
                    if fn is not None and len(remaining[c]):
                        remaining[c] = fn(remaining[c], fixed)
                # a refit may move a candidate onto a fixed object
                _drop_overlapping(remaining, fixed, config, ids)
        t_refit = time.perf_counter() - t0
        blocks = [remaining[c] for c in classes]
        un, ra, ncl = [], [], 0
        for c, b in zip(classes, blocks, strict=True):
            U, x, k = _unaries(b, heatmaps[c], camera, sig[c], config)
            un.append(U)
            ra.append(x)
            ncl += k
        t1 = time.perf_counter()
        graph, info = build_graph(blocks, un, ra, priors, config, fixed=fixed if it > 1 else (),
                                  unary_clipped=ncl)
        t2 = time.perf_counter()
        n = graph.n_variables
        if keep_graphs:
            graphs.append(RoundGraph(
                it, graph, tuple(c for c, b in zip(classes, blocks, strict=True) for _ in range(len(b))),
                np.concatenate([ids[c] for c in classes]).astype(np.int64) if classes else np.zeros(0, np.int64)))
        fallback = False
        if n:
            params = dict(config.solver_params)
            if "seed" not in params and "seed" in solvers.get(config.solver)._param_names():
                params["seed"] = config.seed
            res = solvers.solve(graph, config.solver, **params)
            labels = np.asarray(res.labels, int)
            status, energy, bound = str(res.status), float(res.energy), res.bound
            stop_reason = _stop_reason(res)
            # an unproven labeling may be worse than selecting nothing (always feasible: every
            # hard constraint here forbids selecting, never requires it)
            empty = np.zeros(n, int)
            e0 = float(graph.energy(empty))
            if not energy <= e0:
                labels, energy, fallback = empty, e0, True
        else:
            labels = np.zeros(0, int)
            status, energy, bound, stop_reason = "EMPTY", 0.0, None, None
        t3 = time.perf_counter()
        offs = np.cumsum([0] + [len(b) for b in blocks])
        new = 0
        for bi, c in enumerate(classes):
            lab = labels[offs[bi]:offs[bi + 1]].astype(bool)
            idx = np.flatnonzero(lab)
            if len(idx):
                sel_blocks[c].append(blocks[bi].take(idx))
                sel_scores[c].append(ra[bi][idx])
                sel_en[c].append((info.unary + info.context)[offs[bi] + idx])
                sel_it[c].append(np.full(len(idx), it))
                new += len(idx)
            remaining[c] = blocks[bi].take(np.flatnonzero(~lab))
            ids[c] = ids[c][~lab]
        stats.append({
            "iteration": it, "candidates": n, "selected": new,
            "pairwise_factors": info.n_pairwise, "exclusions": info.n_exclusions,
            "unary_clipped": info.unary_clipped, "pair_terms": info.n_pair_terms,
            "pair_clipped": info.pair_clipped, "solver": config.solver, "status": status,
            "stop_reason": stop_reason, "empty_fallback": fallback,
            "energy": energy, "bound": None if bound is None else float(bound),
            "time_refit": t_refit, "time_unary": t1 - t0 - t_refit, "time_graph": t2 - t1,
            "time_solve": t3 - t2,
        })
        if new == 0:
            break

    def cat(lst, empty):
        return np.concatenate(lst) if lst else empty

    selected = []
    for c in classes:
        if sel_blocks[c]:
            selected.append(CandidateBlock.concat(sel_blocks[c]))
        else:
            selected.append(candidates[c].take(np.zeros(0, int)))
    return InferenceResult(
        classes=classes, selected=selected,
        scores=[cat(sel_scores[c], np.zeros(0)) for c in classes],
        energies=[cat(sel_en[c], np.zeros(0)) for c in classes],
        iteration=[cat(sel_it[c], np.zeros(0, int)) for c in classes],
        stats=stats, graphs=graphs,
    )
