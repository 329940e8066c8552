"""The factor graph of one round: candidates -> :class:`factors.FactorGraph`.

Each candidate (one row of :class:`~seethrough_pgm.candidates.Candidates`) is a binary
variable; unaries from the detector's maps, pairwise factors from the pair prior, exclusions
from overlapping boxes (see :mod:`seethrough_pgm.inference` for the energies). The logit is
:func:`factors.neg_logit`, the one the density-based pairwise factors use too; every value
reaching it is clipped first (:func:`clip_unit`, which also counts the clipping).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from factors import FactorGraph, add_density_pairwise, neg_logit
from seethrough_pgm.candidates.record import Candidates
from seethrough_pgm.inference.config import InferenceConfig
from seethrough_pgm.keypoints import keypoint_maps
from seethrough_pgm.world.boxes import overlap_fraction

__all__ = ["GraphInfo", "PairDensity", "build_graph", "clip_unit", "floor_profile", "log_q", "neg_logit", "pair_energies",
           "unary_ratios", "unary_terms"]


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




# ------------------------------------------------------------------------------ unaries
def _windows(uv: np.ndarray, heatmaps, sigma: float, mask: np.ndarray | None = None):
    """The candidate's own maps ``n`` and the detector's ``m`` on each keypoint's window,
    ``[N, C, P, P]`` each (0 outside the map and at absent or masked keypoints)."""
    uv = np.asarray(uv, float)
    maps = heatmaps.maps
    C, h, w = maps.shape
    if uv.ndim != 3 or uv.shape[1:] != (C, 2):
        raise ValueError(f"uv must have shape [N, {C}, 2], got {uv.shape}")
    N = len(uv)
    q = heatmaps.to_map(uv)  # [N, C, 2]
    s_map = heatmaps.sigma_to_map(sigma)
    r = int(math.ceil(3.0 * s_map))
    P = 2 * r + 1
    bad = ~np.isfinite(q).all(-1)
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != (N, C):
            raise ValueError(f"mask must have shape [{N}, {C}], got {mask.shape}")
        bad = bad | ~mask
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
    return n, m


def unary_terms(uv: np.ndarray, heatmaps, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-keypoint parts of the unary ratio: ``(|n (.) m|^2, |n (.) n|^2)`` on each keypoint's
    window, ``[N, C]`` each, so that the ratio over any set S of keypoints is
    ``sqrt(sum_S a / sum_S b)`` (what the occlusion-aware pair terms use)."""
    uv = np.asarray(uv, float)
    if len(uv) == 0:
        C = heatmaps.maps.shape[0]
        return np.zeros((0, C)), np.zeros((0, C))
    n, m = _windows(uv, heatmaps, sigma)
    return np.sum((n * m) ** 2, axis=(2, 3)), np.sum(n ** 4, axis=(2, 3))


def unary_ratios(uv: np.ndarray, heatmaps, sigma: float, mask: np.ndarray | None = None) -> np.ndarray:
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
    mask : bool array [N, C], optional
        Keypoints to count (both norms): False drops a keypoint's window, as for a keypoint
        hidden by an object in front (:mod:`seethrough_pgm.inference.occlusion`). None: all.

    Returns
    -------
    array [N]; 0 where no counted keypoint of the candidate falls on the map (then ``|n|`` is 0).
    """
    uv = np.asarray(uv, float)
    C = heatmaps.maps.shape[0]
    if uv.ndim != 3 or uv.shape[1:] != (C, 2):
        raise ValueError(f"uv must have shape [N, {C}, 2], got {uv.shape}")
    if len(uv) == 0:
        return np.zeros(0)
    n, m = _windows(uv, heatmaps, sigma, mask)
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


#: Width (metres) of the distance ramps of the floor's profile (:func:`floor_profile`).
FLOOR_RAMP_M = 0.1
#: Relative azimuth (radians) from which two near chairs face apart (``|dtheta|`` > 90 deg),
#: and the width of that ramp (15 deg).
FACING_APART_RAD = math.pi / 2
FACING_RAMP_RAD = math.pi / 12


def floor_profile(poses_a: np.ndarray, poses_b: np.ndarray, min_distance: float,
                  facing_distance: float = 0.0) -> np.ndarray:
    """Where the arrangement-agnostic floor applies, in [0, 1] per pair.

    It knows only what no arrangement of the scene database breaks: 0 for floor distances
    below ``min_distance`` (closer than chairs stand), and 0 for chairs nearer than
    ``facing_distance`` whose azimuths differ by more than 90 degrees (chairs that close face
    the same way or across a corner, not apart: facing pairs stand across a table, 1 m and
    more); 1 elsewhere, with linear ramps of 0.1 m and 15 degrees. Symmetric in a and b.
    """
    a, b = np.asarray(poses_a, float), np.asarray(poses_b, float)
    d = np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1])
    r = np.clip((d - min_distance) / FLOOR_RAMP_M, 0.0, 1.0)
    if facing_distance > 0:
        dth = np.abs((b[..., 2] - a[..., 2] + math.pi) % (2 * math.pi) - math.pi)
        apart = np.clip((dth - FACING_APART_RAD) / FACING_RAMP_RAD + 0.5, 0.0, 1.0)
        near = np.clip((facing_distance - d) / FLOOR_RAMP_M + 0.5, 0.0, 1.0)
        r = r * (1.0 - apart * near)
    return r


def log_q(lr: np.ndarray, neutral: float, floor: float | np.ndarray = 0.0) -> np.ndarray:
    """``log q``, ``q = (floor + x) / (1 + floor + x)``, ``x = exp(lr) / neutral``: the pair's
    prior value mapped into (0, 1), ``-logit(q) = -log(floor + x)`` (see
    :attr:`InferenceConfig.pair_floor`); computed stably in ``lr`` (``log(g / g_peak)``)."""
    lr = np.asarray(lr, float)
    if np.ndim(floor) == 0 and float(floor) == 0.0:  # the paper's: bit for bit as before
        return -np.logaddexp(0.0, np.log(neutral) - lr)  # log(1 / (1 + r / g))
    lx = lr - math.log(neutral)
    floor = np.broadcast_to(np.asarray(floor, float), lx.shape)
    with np.errstate(divide="ignore"):
        la = np.logaddexp(np.log(floor), lx)  # log(floor + x); log 0 = -inf adds nothing
    return la - np.logaddexp(0.0, la)


def _floor(config: InferenceConfig, poses_a: np.ndarray, poses_b: np.ndarray):
    if config.pair_floor <= 0:
        return 0.0
    return config.pair_floor * floor_profile(poses_a, poses_b, config.pair_floor_min_distance,
                                             config.pair_floor_facing_distance)


def pair_energies(density: PairDensity, poses_a: np.ndarray, poses_b: np.ndarray,
                  eps: float, beta: float = 1.0, neutral: float = 1.0,
                  floor: float | np.ndarray = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``-logit(clip(q) ** beta)`` with ``q`` of :func:`log_q` (``g = density / peak``; at
    ``floor`` 0, ``q = g / (g + neutral)``), for paired rows; returns energies and where
    clipping fired."""
    if len(poses_a) == 0:
        return np.zeros(0), np.zeros(0, bool)
    lr = np.asarray(density.log_ratio(poses_a, poses_b), float)
    if np.ndim(floor) == 0 and float(floor) == 0.0:
        # q = g / (g + r) = sigmoid(lr - log r), computed stably (the paper's, as before)
        q = 1.0 / (1.0 + np.exp(np.clip(np.log(neutral) - lr, -700, 700)))
    else:
        q = np.exp(log_q(lr, neutral, floor))
    q, clipped = clip_unit(q, eps)
    return neg_logit(q ** beta, _power_eps(eps, beta)), clipped


def _power_eps(eps: float, beta: float) -> float:
    """A clip for :func:`factors.neg_logit` that leaves ``q ** beta`` alone for every ``q`` in
    ``[eps, 1 - eps]`` (the context term is ``-logit(clip(q) ** beta)``, clipped before the
    power): ``q ** beta`` lies in ``[eps ** beta, (1 - eps) ** beta]``, so half the smaller of
    ``eps ** beta`` and ``1 - (1 - eps) ** beta`` clips nothing (the half: a margin far above
    any rounding of the power). Floored at the smallest normal float (a ``beta`` over about 100
    would underflow it)."""
    return max(0.5 * min(eps ** beta, 1.0 - (1.0 - eps) ** beta), float(np.finfo(float).tiny))


class _MappedDensity:
    """A "density" over pair features ``[pose_a, pose_b]`` (8 numbers) whose log value is
    ``log q`` of :func:`log_q`: with ``log_peak = 0`` the density-based pairwise factor of
    ``factors`` then charges exactly ``-logit(clip(q))``."""

    def __init__(self, density: PairDensity, config: InferenceConfig) -> None:
        self.density, self.config = density, config

    def score_samples(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, float)
        a, b = X[:, :4], X[:, 4:]
        lr = np.asarray(self.density.log_ratio(a, b), float)
        return log_q(lr, self.config.pair_neutral, _floor(self.config, a, b))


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


def _name(block) -> str:
    """The class of a block of candidates (one class per block)."""
    c = block.cls
    return c if isinstance(c, str) else (str(c[0]) if len(c) else "")


def build_graph(
    blocks: Sequence[Candidates],
    unaries: Sequence[np.ndarray],
    ratios: Sequence[np.ndarray],
    priors: Mapping,
    config: InferenceConfig,
    fixed: Sequence[Candidates] = (),
    unary_clipped: int = 0,
):
    """The factor graph over the candidates of several classes.

    Parameters
    ----------
    blocks : sequence of Candidates
        Candidates, one block per class; variables are numbered block after block.
    unaries : sequence of arrays
        ``w_unary * -logit(x) + unary_bias`` per candidate of each block.
    ratios : sequence of arrays
        Clipped ratios ``x`` (kept for the scores).
    priors : mapping
        ``(class_a, class_b)`` (or ``"a-b"``) -> :class:`PairDensity`.
    config : InferenceConfig
    fixed : sequence of Candidates
        Objects selected in earlier rounds (context unaries only).

    Returns
    -------
    graph : factors.FactorGraph
    info : GraphInfo
    """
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
                dens = _density_key(priors, _name(b), _name(f))
                if dens is None or len(f) == 0 or len(b) == 0:
                    continue
                e = _pairs_within(b.poses, f.poses, config.delta_r, same=False)
                pa, pf = b.poses[e[:, 0]], f.poses[e[:, 1]]
                E, cl = pair_energies(dens, pa, pf, config.eps_pair, config.beta,
                                      config.pair_neutral, _floor(config, pa, pf))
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
                dens = _density_key(priors, _name(a), _name(b))
                if dens is not None:
                    e = _pairs_within(a.poses, b.poses, config.delta_r, same)
                    edges = np.stack([offs[bi] + e[:, 0], offs[bj] + e[:, 1]], 1)
                    rep = add_density_pairwise(
                        graph, edges, np.concatenate([a.poses[e[:, 0]], b.poses[e[:, 1]]], 1),
                        _MappedDensity(dens, config), weight=config.w_pair,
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


