"""Stage 1: pair proposals (paper: initial object fitting with ``L_init``).

Every pair of detected keypoints of *different* types ``(u, v)`` is fitted with the paper's
``L_init`` (alpha_1 = alpha_2 = 1)::

    L_init = sum_{i in {u,v}} |z_i - q_i|^2 / W^2 + alpha_1 (s - 1)^2 + alpha_2 |p|^2

over floor translation (x, z), azimuth theta, scale s and whitened shape p. Units: image
residuals in pixels divided by the image width ``W``; ``p`` in standard deviations of the
template's PCA. Two points leave the azimuth ambiguous, so every pair starts from ``n_starts``
azimuths (translation initialised by intersecting each keypoint's ray with the horizontal plane
at its template height) and the distinct minima are kept; depth and azimuth hypotheses follow
(:class:`~seethrough_pgm.candidates.config.CandidateConfig`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from seethrough_pgm.candidates.config import CandidateConfig
from seethrough_pgm.candidates.fit import _make, _Model, _wrap, _wrap_period, solve_pairs
from seethrough_pgm.candidates.record import Candidates
from seethrough_pgm.keypoints import Heatmaps, keypoint_maps, stride_transform

if TYPE_CHECKING:  # pragma: no cover
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.world.camera import Camera

__all__ = ["heatmaps_from_peaks", "pair_index", "pair_problems", "propose_pairs"]

#: The default configuration (the functions' default argument).
_DEFAULTS = CandidateConfig()


def pair_index(counts: Sequence[int]) -> np.ndarray:
    """All pairs of peaks of different keypoint types.

    Parameters
    ----------
    counts : sequence of int
        Number of peaks per keypoint type.

    Returns
    -------
    ndarray [P, 2, 2] of int
        ``(type, peak)`` of both members, ``type_a < type_b``.

    >>> pair_index([2, 1, 0]).tolist()
    [[[0, 0], [1, 0]], [[0, 1], [1, 0]]]
    """
    counts = np.asarray(counts, dtype=np.int64)
    t = np.repeat(np.arange(len(counts)), counts)
    i = np.concatenate([np.arange(c) for c in counts]) if len(counts) else np.zeros(0, np.int64)
    a, b = np.triu_indices(len(t), k=1)
    keep = t[a] != t[b]
    a, b = a[keep], b[keep]
    return np.stack([np.stack([t[a], i[a]], -1), np.stack([t[b], i[b]], -1)], 1).astype(np.int64)


def heatmaps_from_peaks(
    peaks: Sequence[np.ndarray],
    channels: Sequence[str],
    image_size: tuple[int, int],
    sigma: float = 3.0,
    stride: int = 1,
    cls: str | None = None,
) -> Heatmaps:
    """Soft maps rendered from peak lists (max over peaks), e.g. for ground-truth studies.

    Parameters
    ----------
    peaks : sequence of ndarray [n_i, 2 or 3]
        One array of image points per channel (a third column, a score, scales the peak).
    channels : sequence of str
        Channel names.
    image_size : (W, H)
    sigma : float
        Gaussian sigma in image pixels.
    stride : int
        Map stride (the maps are ``ceil(H / stride) x ceil(W / stride)``).
    """
    if len(peaks) != len(channels):
        raise ValueError(f"{len(peaks)} peak lists for {len(channels)} channels")
    W, H = (int(v) for v in image_size)
    h, w = -(-H // stride), -(-W // stride)
    scale, offset = stride_transform(stride, (W, H))
    maps = np.zeros((len(channels), h, w), np.float32)
    for c, pk in enumerate(peaks):
        pk = np.asarray(pk, dtype=np.float64)
        if pk.size == 0:
            continue
        pk = pk.reshape(-1, pk.shape[-1])[:, :3]
        xy = pk[:, :2] * np.asarray(scale) + np.asarray(offset)
        g = keypoint_maps(xy, (h, w), sigma * 0.5 * (scale[0] + scale[1]))
        if pk.shape[1] > 2:
            g = g * pk[:, 2, None, None].astype(np.float32)
        maps[c] = g.max(0)
    classes = (cls,) * len(channels) if cls else ()
    return Heatmaps(maps=maps, channels=tuple(channels), image_size=(W, H), stride=stride,
                    scale=scale, offset=offset, classes=classes)


def _class_peaks(obj: ObjectClass, peaks, heatmaps: Heatmaps | None, max_peaks: int) -> list[np.ndarray]:
    """Peak lists per class keypoint (image x, y, score), validated."""
    if isinstance(peaks, Mapping):
        lists = []
        for kn, ch in zip(obj.keypoint_names, obj.channels, strict=True):
            lists.append(peaks.get(kn, peaks.get(ch, np.zeros((0, 3)))))
    else:
        peaks = list(peaks)
        if heatmaps is not None and len(peaks) == len(heatmaps.channels):
            lists = []
            for ch in obj.channels:
                try:
                    i = heatmaps.index(ch, obj.name if heatmaps.classes else None)
                except KeyError:
                    lists.append(np.zeros((0, 3)))
                    continue
                lists.append(peaks[i])
        elif len(peaks) == obj.n_keypoints:
            lists = peaks
        else:
            raise ValueError(
                f"got {len(peaks)} peak lists; expected one per heatmap channel or one per "
                f"{obj.name} keypoint ({obj.n_keypoints}), or a dict keyed by keypoint name"
            )
    out = []
    for name, pk in zip(obj.keypoint_names, lists, strict=True):
        a = np.asarray(pk, dtype=np.float64)
        if a.size == 0:
            out.append(np.zeros((0, 4)))
            continue
        if a.ndim != 2 or a.shape[1] not in (2, 3):
            raise ValueError(f"peaks of {name!r} must have shape [n, 2] or [n, 3], got {a.shape}")
        if a.shape[1] == 2:
            a = np.concatenate([a, np.ones((len(a), 1))], 1)
        a = np.concatenate([a, np.arange(len(a), dtype=np.float64)[:, None]], 1)  # original index
        a = a[np.isfinite(a[:, :3]).all(1)]
        if len(a) > max_peaks:
            a = a[np.argsort(-a[:, 2], kind="stable")[:max_peaks]]
        out.append(a)
    return out


def pair_problems(
    obj: ObjectClass,
    camera: Camera,
    peaks: Sequence[np.ndarray] | Mapping[str, np.ndarray],
    config: CandidateConfig = _DEFAULTS,
    heatmaps: Heatmaps | None = None,
) -> dict[str, np.ndarray] | None:
    """The pair problems of stage 1 before solving (``None`` when there are none).

    Returns a dict: ``pairs [Np, 2, 2]`` (type, index in the truncated peak list), ``q [Np, 2,
    2]`` image points, ``kp [Np, 2]`` keypoint indices, ``starts [Np, S, 4 + k]`` initial
    parameters (one per azimuth start), ``peaks`` (all peaks, ``x, y, score, original index``)
    and ``flat_index [Np, 2]`` (rows of ``peaks``).
    """
    pk = _class_peaks(obj, peaks, heatmaps, config.max_peaks)
    pairs = pair_index([len(a) for a in pk])
    if len(pairs) == 0:
        return None
    S = int(config.n_starts)
    flat = np.concatenate(pk)  # [n_all, 4]: x, y, score, original index
    offs = np.concatenate([[0], np.cumsum([len(a) for a in pk])[:-1]]).astype(np.int64)
    fidx = offs[pairs[..., 0]] + pairs[..., 1]  # [Np, 2] rows of flat
    q = flat[fidx, :2]  # [Np,2,2]
    idx = pairs[:, :, 0]  # keypoint index per member

    # translation init: each keypoint's ray meets the plane at its template height
    rays = camera.rays(q)  # [Np,2,3]
    C = camera.center
    h = obj.template.mean_[idx, 1]  # [Np,2]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (h - C[1]) / rays[..., 1]
    hit = np.isfinite(lam) & (lam > 0)
    Pw = C + lam[..., None] * rays  # [Np,2,3]
    # pairs one above the other (horizontally closer than vertical_pair_m in the template) leave
    # the azimuth free: they start from `mult` times as many azimuths
    mult = 1
    if config.vertical_pair_m is not None and config.vertical_starts > S:
        mult = -(-int(config.vertical_starts) // S)
    S = S * mult
    th0 = np.arange(S) * (2 * np.pi / S)
    c, s = np.cos(th0), np.sin(th0)
    kxz = obj.template.mean_[idx][..., [0, 2]]  # [Np,2,2]
    # R_y(theta) k in xz: (c kx + s kz, -s kx + c kz)
    rkx = c[None, None] * kxz[..., 0, None] + s[None, None] * kxz[..., 1, None]  # [Np,2,S]
    rkz = -s[None, None] * kxz[..., 0, None] + c[None, None] * kxz[..., 1, None]
    px = Pw[..., 0, None] - rkx
    pz = Pw[..., 2, None] - rkz
    wgt = hit[..., None].astype(float)
    n_hit = wgt.sum(1)  # [Np,1]
    with np.errstate(invalid="ignore", divide="ignore"):
        x0 = np.where(hit[..., None], px, 0).sum(1) / n_hit
        z0 = np.where(hit[..., None], pz, 0).sum(1) / n_hit
    ok_pair = n_hit[:, 0] > 0
    if config.pair_gate_m is not None:
        db = obj.models[:, :, [0, 2]]
        dmax = np.linalg.norm(db[:, :, None] - db[:, None], axis=-1).max(0)  # [K, K]
        d_obs = np.linalg.norm(Pw[:, 0, [0, 2]] - Pw[:, 1, [0, 2]], axis=-1)
        both = hit.all(1)
        ok_pair &= ~both | (d_obs <= dmax[idx[:, 0], idx[:, 1]] + config.pair_gate_m)
    if not ok_pair.any():
        return None
    pairs, q, idx, x0, z0 = pairs[ok_pair], q[ok_pair], idx[ok_pair], x0[ok_pair], z0[ok_pair]
    fidx = fidx[ok_pair]
    Np = len(pairs)
    active = np.broadcast_to(np.arange(S) % mult == 0, (Np, S)).copy()
    if mult > 1:
        kxz0 = obj.template.mean_[idx][..., [0, 2]]
        active |= (np.linalg.norm(kxz0[:, 0] - kxz0[:, 1], axis=-1) < config.vertical_pair_m)[:, None]

    params0 = np.zeros((Np, S, 4 + obj.n_shape))
    params0[..., 0] = x0
    params0[..., 1] = z0
    params0[..., 2] = th0[None]
    params0[..., 3] = 1.0
    return {"pairs": pairs, "flat_index": fidx, "peaks": flat, "q": q, "kp": idx, "starts": params0,
            "active": active}


def propose_pairs(
    obj: ObjectClass,
    camera: Camera,
    peaks: Sequence[np.ndarray] | Mapping[str, np.ndarray],
    config: CandidateConfig = _DEFAULTS,
    heatmaps: Heatmaps | None = None,
) -> Candidates:
    """Stage 1: fit ``L_init`` to every pair of peaks of different types, from several azimuths.

    Returns the distinct minima (``L`` is NaN); ``source`` records each seed pair. With
    ``config.depth_scales``, the depth hypotheses of raised pairs follow (scale locked), and
    with ``config.azimuth_offsets_deg`` the azimuth hypotheses (azimuth locked); ``locked``
    marks both, and :func:`refine_candidates` keeps them fixed.
    """
    prob = pair_problems(obj, camera, peaks, config, heatmaps)
    if prob is None:
        return Candidates.empty(obj.name, obj.n_keypoints, obj.n_shape)
    pairs, fidx, flat, q, idx, params0 = (prob[k] for k in ("pairs", "flat_index", "peaks", "q", "kp", "starts"))
    Np, S = params0.shape[:2]
    model = _Model(obj.template, camera, torch.float64)
    act = prob["active"].reshape(-1)
    P_ = params0.reshape(Np * S, model.P).copy()
    cost = np.full(Np * S, np.inf)
    P_[act], cost[act] = solve_pairs(
        obj, camera, np.repeat(q, S, axis=0)[act], np.repeat(idx, S, axis=0)[act],
        P_[act], config, _model=model, groups=np.repeat(np.arange(Np), S)[act],
        period=2 * np.pi / obj.azimuth_symmetry,
    )
    P_ = P_.reshape(Np, S, model.P)
    cost = cost.reshape(Np, S)
    good = _kept_fits(P_, cost, config)
    # distinct minima per pair: drop a start close to a better start of the same pair
    order = np.argsort(np.where(good, cost, np.inf), axis=1, kind="stable")
    # the good starts come first in each row: only the first (most good per pair) columns matter
    ng = int(good.sum(1).max()) if good.size else 0
    S = max(ng, 1)
    order = order[:, :S]
    Ps = np.take_along_axis(P_, order[..., None], 1)
    cs = np.take_along_axis(cost, order, 1)
    gs = np.take_along_axis(good, order, 1)
    dpos = np.linalg.norm(Ps[:, :, None, :2] - Ps[:, None, :, :2], axis=-1)
    per = 2 * np.pi / obj.azimuth_symmetry  # a two-fold table at theta and theta + pi is one minimum
    dth = np.abs(_wrap_period(Ps[:, :, None, 2] - Ps[:, None, :, 2], per))
    close = (dpos < config.distinct_m) & (dth < math.radians(config.distinct_deg))
    earlier = np.tril(np.ones((S, S), bool), k=-1)  # [j, i]: i < j
    dup = (close & earlier[None] & gs[:, None, :]).any(-1)
    keep = gs & ~dup
    pi, si = np.nonzero(keep)
    sel = Ps[pi, si]
    c_sel = cs[pi, si]
    locked = np.zeros(len(sel), bool)
    if config.depth_scales and len(sel):
        h_kp = obj.template.mean_[idx, 1]  # [Np, 2]
        raised = (h_kp > config.floor_height_m).all(1)[pi]
        hp = np.flatnonzero(raised)
        if len(hp):
            Cc = camera.center
            ff, rep = _depth_factors(config, h_kp[pi[hp]].mean(1) * sel[hp, 3],
                                     np.hypot(sel[hp, 0] - Cc[0], sel[hp, 1] - Cc[2]), Cc[1])
            F = rep  # [len(hp)] hypotheses per minimum
            base = np.repeat(sel[hp], F, 0)
            # start along the camera ray: the pair's mean height h becomes f h, so its floor
            # distance from the camera scales by (Hc - f h) / (Hc - h)
            hm = np.repeat(h_kp[pi[hp]].mean(1) * sel[hp, 3], F)
            with np.errstate(divide="ignore", invalid="ignore"):
                g = (Cc[1] - ff * hm) / (Cc[1] - hm)
            g = np.where(np.isfinite(g) & (g > 0), g, 1.0)
            st = base.copy()
            st[:, 0] = Cc[0] + g * (base[:, 0] - Cc[0])
            st[:, 1] = Cc[2] + g * (base[:, 1] - Cc[2])
            st[:, 3] = base[:, 3] * ff
            hq = np.repeat(q[pi[hp]], F, 0)
            hk = np.repeat(idx[pi[hp]], F, 0)
            lk = np.zeros((len(st), model.P), bool)
            lk[:, 3] = True  # the scale
            P2, c2 = solve_pairs(obj, camera, hq, hk, st, config, _model=model, lock=lk)
            g2 = _kept_fits(P2, c2, config)
            sel = np.concatenate([sel, P2[g2]])
            c_sel = np.concatenate([c_sel, c2[g2]])
            pi = np.concatenate([pi, np.repeat(pi[hp], F)[g2]])
            locked = np.concatenate([locked, np.ones(int(g2.sum()), bool)])
    theta_locked = np.zeros(len(sel), bool)
    if config.azimuth_offsets_deg and len(sel):
        sel, c_sel, pi, locked, theta_locked = _azimuth_hypotheses(
            obj, camera, config, model, q, idx, sel, c_sel, pi, locked)
    src = pairs[pi].copy()
    src[..., 1] = flat[fidx[pi], 3].astype(np.int64)  # index in the caller's peak list
    return _make(obj, model, sel, L=np.full(len(sel), np.nan), L_init=c_sel, source=src,
                 locked=np.stack([locked, theta_locked], 1))


def _kept_fits(P: np.ndarray, cost: np.ndarray, config: CandidateConfig) -> np.ndarray:
    """Pair fits ``P [..., 4 + k]`` (cost ``L_init``) worth keeping: the RMS of the two
    keypoints' residuals (the data part of the cost, fraction of the image width) below
    ``max_init_rms`` and the scale inside ``scale_range`` (dropped, never clamped)."""
    reg = config.alpha1 * (P[..., 3] - 1) ** 2 + config.alpha2 * (P[..., 4:] ** 2).sum(-1)
    rms = np.sqrt(np.maximum(cost - reg, 0) / 2)
    lo, hi = config.scale_range
    return np.isfinite(cost) & (rms < config.max_init_rms) & (P[..., 3] > lo) & (P[..., 3] < hi)


def _geometric_azimuth(obj: ObjectClass, camera: Camera, q: np.ndarray, kp: np.ndarray, height: np.ndarray):
    """Azimuth that puts template keypoints ``kp [N, 2]`` (at one height) on the floor-plane
    points where their rays ``q [N, 2, 2]`` meet the plane ``y = height [N]``; also those points
    ``[N, 2, 3]`` and a ``[N]`` mask of rays that meet it in front of the camera.

    The object's rotation ``R_y(theta)`` turns the object-frame segment ``k_v - k_u`` (angle
    ``phi_o = atan2(dz, dx)``) into the world one (``phi_o - theta``), so ``theta = phi_o - phi_w``.
    For two points at one height ``phi_w`` does not depend on the height."""
    rays = camera.rays(q)  # [N, 2, 3]
    C = camera.center
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (height[:, None] - C[1]) / rays[..., 1]
    ok = (np.isfinite(lam) & (lam > 0)).all(1)
    Pw = C + np.where(np.isfinite(lam), lam, 0.0)[..., None] * rays
    dw = Pw[:, 1] - Pw[:, 0]
    ko = obj.template.mean_[kp]  # [N, 2, 3]
    do = ko[:, 1] - ko[:, 0]
    th = np.arctan2(do[:, 2], do[:, 0]) - np.arctan2(dw[:, 2], dw[:, 0])
    return _wrap(th), Pw, ok


def _azimuth_hypotheses(obj, camera, config, model, q, idx, sel, c_sel, pi, locked):
    """Append azimuth-locked re-solves (``config.azimuth_offsets_deg``) of every minimum and
    depth hypothesis of a raised pair at near-equal template heights."""
    h_kp = obj.template.mean_[idx, 1]  # [Np, 2]
    eq = (h_kp > config.floor_height_m).all(1) & (np.abs(h_kp[:, 0] - h_kp[:, 1]) <= config.azimuth_equal_height_m)
    rows = np.flatnonzero(eq[pi])
    theta_locked = np.zeros(len(sel), bool)
    if not len(rows):
        return sel, c_sel, pi, locked, theta_locked
    s_row = sel[rows, 3]
    hm = h_kp[pi[rows]].mean(1)
    th_g, Pw, ok = _geometric_azimuth(obj, camera, q[pi[rows]], idx[pi[rows]], s_row * hm)
    rows, s_row, th_g, Pw = rows[ok], s_row[ok], th_g[ok], Pw[ok]
    off = np.radians(np.unique(np.asarray(config.azimuth_offsets_deg, dtype=np.float64)))
    F = len(off)
    th = _wrap(np.repeat(th_g, F) + np.tile(off, len(rows)))
    r = np.repeat(rows, F)
    s_r = np.repeat(s_row, F)
    # start: the template (p = 0, scale kept) with the pair's midpoint on the rays' midpoint
    kmid = obj.template.mean_[idx[pi[r]]].mean(1)  # [n, 3]
    Pmid = np.repeat(Pw.mean(1), F, 0)
    c, sn = np.cos(th), np.sin(th)
    st = np.zeros_like(sel[r])
    st[:, 0] = Pmid[:, 0] - s_r * (c * kmid[:, 0] + sn * kmid[:, 2])
    st[:, 1] = Pmid[:, 2] - s_r * (-sn * kmid[:, 0] + c * kmid[:, 2])
    st[:, 2] = th
    st[:, 3] = s_r
    # the start already puts both keypoints on their rays at the hypothesised height: only the
    # shape moves (a free translation would trade the width against depth again, the image
    # residual weighing little against alpha_2 |p|^2); the refinement then frees x, z
    lk = np.zeros((len(st), model.P), bool)
    lk[:, :4] = True
    P2, c2 = solve_pairs(obj, camera, q[pi[r]], idx[pi[r]], st, config, _model=model, lock=lk)
    g2 = _kept_fits(P2, c2, config)
    n2 = int(g2.sum())
    return (np.concatenate([sel, P2[g2]]), np.concatenate([c_sel, c2[g2]]), np.concatenate([pi, pi[r][g2]]),
            np.concatenate([locked, locked[r][g2]]), np.concatenate([theta_locked, np.ones(n2, bool)]))


def _depth_factors(config: CandidateConfig, h: np.ndarray, dist: np.ndarray, cam_h: float):
    """Scale factors of the depth hypotheses: ``(factors [sum(n)], n [M])`` for ``M`` minima
    whose pairs sit at mean height ``h`` (m) and floor distance ``dist`` (m) from a camera at
    height ``cam_h``.

    ``config.depth_scales`` always; with ``config.depth_step_m``, more factors within their range
    so that neighbouring hypotheses lie at most that far apart on the floor (scaling the object
    by ``df`` moves it ``dist h df / |cam_h - h|`` along the ray: 5% is 0.25 m at 4 m for a
    chair's back top, 0.08 m for its seat).
    """
    f0 = np.unique(np.asarray(config.depth_scales, dtype=np.float64))
    M = len(h)
    if config.depth_step_m is None or len(f0) < 2:
        return np.tile(f0, M), np.full(M, len(f0), np.int64)
    lo, hi = float(f0[0]), float(f0[-1])
    with np.errstate(divide="ignore", invalid="ignore"):
        df = config.depth_step_m * np.abs(cam_h - h) / (dist * h)
    df = np.where(np.isfinite(df) & (df > 0), df, np.inf)
    # at most depth_max_hypotheses per minimum, whatever the geometry
    n = np.clip(np.ceil((hi - lo) / np.maximum(df, 1e-6)).astype(np.int64) + 1, len(f0),
                max(config.depth_max_hypotheses - len(f0), len(f0)))
    if M == 0:
        return np.zeros(0), np.zeros(0, np.int64)
    # one factor grid per distinct count (a handful), gathered per minimum
    u, inv = np.unique(np.where(n <= len(f0), 0, n), return_inverse=True)  # 0: the given factors
    grids = []
    for v in u.tolist():
        g = np.union1d(f0, np.linspace(lo, hi, v)) if v else f0
        grids.append(g[np.abs(g - 1.0) > 1e-9] if v else g)  # 1.0 is the free fit itself
    lens = np.array([len(g) for g in grids], np.int64)
    pad = np.full((len(u), int(lens.max())), np.nan)
    for i, g in enumerate(grids):
        pad[i, : len(g)] = g
    rows = pad[inv.ravel()]  # [M, longest], row-major: the minima's factors one after another
    return rows[~np.isnan(rows)], lens[inv.ravel()]

