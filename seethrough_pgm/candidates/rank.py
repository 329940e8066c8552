"""Ranking, near-duplicate merging and the per-image cap of refined candidates."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from seethrough_pgm.candidates.config import CandidateConfig
from seethrough_pgm.candidates.fit import _wrap_period
from seethrough_pgm.candidates.record import Candidates

__all__: list[str] = []


def _matched_peaks(uv: np.ndarray, peaks: Sequence[np.ndarray], radius: float) -> np.ndarray:
    """``[n, K]`` int: for each candidate (rows of ``uv [n, K, 2]``) and keypoint, the flat index
    of the nearest peak of that type within ``radius`` px, or -1."""
    n, K = uv.shape[:2]
    M = np.full((n, K), -1, np.int64)
    off = 0
    for k in range(K):
        pk = np.asarray(peaks[k], dtype=np.float64).reshape(-1, np.shape(peaks[k])[-1] if np.size(peaks[k]) else 2)
        if len(pk):
            d = np.linalg.norm(uv[:, k, None, :] - pk[None, :, :2], axis=-1)  # [n, m]
            d = np.where(np.isfinite(d), d, np.inf)
            j = np.argmin(d, 1)
            M[:, k] = np.where(d[np.arange(n), j] < radius, off + j, -1)
            off += len(pk)
    return M


def _coverage_rank(uv: np.ndarray, peaks: Sequence[np.ndarray], radius: float) -> np.ndarray:
    """``[n]`` int: for candidates best ``L`` first, the best rank a candidate has among the
    candidates matching one of its peaks (0: the best explanation of some peak). Filling the
    cap by this rank, then ``L``, gives every peak its best few explanations before any peak
    gets many."""
    M = _matched_peaks(uv, peaks, radius)
    n = len(M)
    m = M >= 0
    if not m.any():
        return np.zeros(n, np.int64)
    rows, cols = np.nonzero(m)
    ids = M[rows, cols]
    # rank of each (candidate, peak) among that peak's candidates: rows are sorted by L already
    o = np.lexsort((rows, ids))
    ids_o, rows_o = ids[o], rows[o]
    first = np.r_[0, np.flatnonzero(np.diff(ids_o)) + 1]
    start = np.repeat(first, np.diff(np.r_[first, len(ids_o)]))
    rk = np.arange(len(ids_o)) - start
    best = np.full(n, np.iinfo(np.int64).max // 2, np.int64)
    np.minimum.at(best, rows_o, rk)
    return best


def _explained_away(uv: np.ndarray, peaks: Sequence[np.ndarray], radius: float) -> np.ndarray:
    """``[n]`` bool: candidates (rows of ``uv [n, K, 2]``, best ``L`` first) whose matched
    peaks (keypoint ``k`` within ``radius`` px of a peak of type ``k``) are a strict subset of
    an earlier candidate's."""
    n = len(uv)
    M = _matched_peaks(uv, peaks, radius)
    m = M >= 0
    cnt = m.sum(1)
    # sub[j, i]: every peak j matches, i matches too
    sub = (~m[:, None, :] | (M[:, None, :] == M[None, :, :])).all(-1)
    strict = sub & (cnt[:, None] < cnt[None, :]) & np.tril(np.ones((n, n), bool), k=-1)
    return strict.any(1)


def _greedy_merge(x: np.ndarray, z: np.ndarray, th: np.ndarray, dist: float, rad: float, period: float,
                  limit: int) -> np.ndarray:
    """Greedy near-duplicate suppression of rows already in rank order: keep a row unless an
    earlier kept row lies within ``dist`` on the floor and ``rad`` in azimuth (modulo
    ``period``); at most ``limit`` rows. Returns the kept rows (ascending).

    The close pairs come from a k-d tree on the floor positions, so the cost grows with the
    number of close pairs, not with rows times survivors."""
    n = len(x)
    if n == 0 or limit <= 0:
        return np.zeros(0, np.int64)
    pairs = cKDTree(np.stack([x, z], 1)).query_pairs(dist, output_type="ndarray")
    if len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        close = (np.hypot(x[a] - x[b], z[a] - z[b]) < dist) & (np.abs(_wrap_period(th[a] - th[b], period)) < rad)
        a, b = a[close], b[close]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        o = np.lexsort((hi, lo))
        lo, hi = lo[o], hi[o]
        start = np.searchsorted(lo, np.arange(n + 1))
    else:
        hi = np.zeros(0, np.int64)
        start = np.zeros(n + 1, np.int64)
    alive = np.ones(n, bool)
    keep = []
    for i in range(n):
        if not alive[i]:
            continue
        keep.append(i)
        if len(keep) >= limit:
            break
        alive[hi[start[i]:start[i + 1]]] = False  # later rows close to a kept one
    return np.asarray(keep, dtype=np.int64)


def _merge(c: Candidates, config: CandidateConfig, symmetry: int = 1, peaks=None) -> Candidates:
    """Greedy near-duplicate merging by ``L`` with the per-image cap.

    Azimuths are compared modulo ``2 pi / symmetry`` (the class's rotational symmetry). With
    ``peaks`` (per keypoint, image x, y...) the cap ranks explained-away candidates last."""
    if len(c) == 0:
        return c
    order = np.argsort(c.L, kind="stable")
    limit = len(order) if peaks is not None else config.max_candidates
    keep = order[_greedy_merge(c.x[order], c.z[order], c.theta[order], config.merge_m,
                               math.radians(config.merge_deg), 2 * np.pi / symmetry, limit)]
    if peaks is not None and len(keep) > config.max_candidates:
        if config.cap_rule == "coverage":
            rk = _coverage_rank(c.keypoints_2d[keep], peaks, float(config.cap_explain_px))
            pos = np.argsort(rk, kind="stable")[: config.max_candidates]
        else:
            dom = _explained_away(c.keypoints_2d[keep], peaks, float(config.cap_explain_px))
            pos = np.concatenate([np.flatnonzero(~dom), np.flatnonzero(dom)])[: config.max_candidates]
        keep = keep[np.sort(pos)]
    return c.select(keep)

