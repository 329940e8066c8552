"""Stage 2: refinement against the soft keypoint maps with the paper's ``L``::

    L = sum_{i=1..K} (1 - m_i(z_i))^2 + alpha_1 (s - 1)^2 + alpha_2 |p|^2

coarse to fine (maps blurred first), then ``L < tau_u`` filtering, near-duplicate merging
(greedy by L) and a per-image cap (:mod:`seethrough_pgm.candidates.rank`). With ``fixed=``
(the paper's refined fitting with the scene prior) the max-mixture term of the pair prior
against fixed, already selected objects is added to ``L_reg``, its component ``k*`` re-chosen
at every iteration.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from seethrough_pgm.candidates.config import CandidateConfig
from seethrough_pgm.candidates.fit import _bilinear, _blur, _free_mask, _lm, _make, _Model, _threads
from seethrough_pgm.candidates.rank import _greedy_merge, _merge
from seethrough_pgm.candidates.record import Candidates
from seethrough_pgm.keypoints import Heatmaps

if TYPE_CHECKING:  # pragma: no cover
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.world.camera import Camera

__all__ = ["refine_candidates"]

#: The default configuration (the functions' default argument).
_DEFAULTS = CandidateConfig()


def _check_heatmaps(obj: ObjectClass, heatmaps: Heatmaps):
    if not isinstance(heatmaps, Heatmaps):
        raise TypeError(f"heatmaps must be a Heatmaps object, got {type(heatmaps).__name__}")
    ch = []
    for name in obj.channels:
        try:
            ch.append(heatmaps.index(name, obj.name if heatmaps.classes else None))
        except KeyError:
            raise ValueError(
                f"heatmaps have no channel {name!r} for class {obj.name!r}; channels: {heatmaps.channels}"
            ) from None
    maps = heatmaps.maps[ch]
    bad = ~np.isfinite(maps).all(axis=(1, 2))
    if bad.any():
        raise ValueError(f"heatmaps contain NaN or inf in channel(s) {[obj.channels[i] for i in np.flatnonzero(bad)]}")
    return maps


def _prior_arrays(priors: Mapping[str, Any], fixed: Candidates | None, obj: ObjectClass):
    """Per-fixed-object GMM arrays (torch) for the max-mixture term, or None."""
    if fixed is None or len(fixed) == 0:
        return None
    # fixed objects of a class without a prior relative to obj have no term (no factor)
    fixed = fixed.select(np.isin(fixed.cls, list(priors)))
    if len(fixed) == 0:
        return None
    classes = sorted(set(fixed.cls.tolist()))
    comp = {c: priors[c].max_mixture_arrays() for c in classes}
    nk = max(len(v["mean"]) for v in comp.values())

    def stack(key, fill):
        rows = []
        for c in fixed.cls.tolist():
            a = comp[c][key]
            padw = [(0, nk - len(a))] + [(0, 0)] * (a.ndim - 1)
            rows.append(np.pad(a, padw, constant_values=fill))
        return torch.as_tensor(np.stack(rows), dtype=torch.float64)

    return {
        "mean": stack("mean", 0.0),  # [F,nk,3]
        "chol": stack("prec_chol", 0.0),  # [F,nk,3,3]
        "logc": stack("log_const", -np.inf),  # [F,nk]  log w_k + log eta_k
        "rmax": torch.as_tensor([priors[c].max_distance for c in fixed.cls.tolist()], dtype=torch.float64),
        "pose": torch.as_tensor(np.stack([fixed.x, fixed.z, fixed.theta], -1), dtype=torch.float64),
    }


def _level_survivors(P: np.ndarray, cost: np.ndarray, config: CandidateConfig, symmetry: int) -> np.ndarray:
    """Rows (ascending) that go on to the next refinement level: greedily by this level's
    cost, a candidate closer than ``level_merge`` times (``merge_m``, ``merge_deg``) to a
    cheaper one is dropped (it would lose the final merge to it); rows of infinite cost go on."""
    fin = np.isfinite(cost)
    idx = np.flatnonzero(fin)
    order = idx[np.argsort(cost[idx], kind="stable")]
    f = float(config.level_merge)
    kept = order[_greedy_merge(P[order, 0], P[order, 1], P[order, 2], f * config.merge_m,
                               math.radians(f * config.merge_deg), 2 * np.pi / symmetry, len(order))]
    return np.sort(np.concatenate([kept, np.flatnonzero(~fin)]))


def refine_candidates(
    obj: ObjectClass,
    camera: Camera,
    heatmaps: Heatmaps,
    candidates: Candidates,
    config: CandidateConfig = _DEFAULTS,
    *,
    fixed: Candidates | None = None,
    priors: Mapping[str, Any] | None = None,
    beta: float = 1.0,
    filter: bool = True,
    peaks: Sequence[np.ndarray] | None = None,
) -> Candidates:
    """Stage 2: refine candidates against the soft maps with the paper's ``L``.

    Parameters the candidates mark in ``locked`` (scale, azimuth) stay where they are.

    Parameters
    ----------
    obj : ObjectClass
    camera : Camera
    heatmaps : Heatmaps
        Maps with a channel for each of ``obj.channels``.
    candidates : Candidates
        Starting points (of class ``obj``), e.g. from :func:`propose_pairs`.
    config : CandidateConfig
    fixed : Candidates, optional
        Already selected objects, held fixed (paper: "Refined object fitting"). For every fixed
        object within the prior's ``max_distance`` of a candidate, the max-mixture term
        ``beta * 1/2 (delta - mu_k*)^T Sigma_k*^-1 (delta - mu_k*)`` is added to ``L_reg``,
        where ``delta`` is the fixed object's relative pose (dx, dz, dtheta) in the
        candidate's frame and ``k*`` the component minimising the max-mixture NLL, re-chosen
        every iteration. The reported ``L`` includes the term (without its constant).
    priors : mapping str -> PairPrior, optional
        Pair priors with ``obj`` as the frame, keyed by the fixed object's class; default
        ``obj.pair_priors``. Fixed objects of a class without a prior get no term.
    beta : float
        Weight of the prior term.
    filter : bool
        Apply ``L < tau_u``, near-duplicate merging and the cap; otherwise return every
        refined candidate in input order.
    peaks : sequence of ndarray, optional
        Peaks per class keypoint (image x, y, ...), for the cap's ranking by peak coverage
        (``config.cap_explain_px``, ``config.cap_rule``); without them the cap keeps the
        lowest ``L``.
    """
    maps_np = _check_heatmaps(obj, heatmaps)
    n = len(candidates)
    if n == 0:
        return Candidates.empty(obj.name, obj.n_keypoints, obj.n_shape)
    if candidates.p.shape[1] < obj.n_shape or np.any(candidates.cls != obj.name):
        raise ValueError(f"refine_candidates needs candidates of class {obj.name!r} with {obj.n_shape} shape parameters")
    dtype = torch.float64
    model = _Model(obj.template, camera, dtype)
    K = obj.n_keypoints
    maps0 = torch.tensor(np.array(maps_np), dtype=dtype)
    ch = torch.arange(K)
    sc, of = heatmaps.scale, heatmaps.offset
    a1, a2 = config.alpha1, config.alpha2
    pr = _prior_arrays(priors if priors is not None else obj.pair_priors, fixed, obj)
    sqb = math.sqrt(max(float(beta), 0.0) / 2.0)

    def prior_terms(params):
        """Residuals [B, F*3] and Jacobian [B, F*3, P] of the max-mixture term."""
        B = params.shape[0]
        F = pr["pose"].shape[0]
        xc, zc, tc = params[:, 0:1], params[:, 1:2], params[:, 2:3]
        dx = pr["pose"][None, :, 0] - xc
        dz = pr["pose"][None, :, 1] - zc
        c, s = torch.cos(tc), torch.sin(tc)
        ex = c * dx - s * dz  # fixed object in the candidate's frame (R_y(theta)^T d)
        ez = s * dx + c * dz
        et = pr["pose"][None, :, 2] - tc
        d = torch.stack([ex, ez, et], -1)  # [B,F,3]
        diff = d[:, :, None, :] - pr["mean"][None]  # [B,F,nk,3]
        diff[..., 2] = torch.remainder(diff[..., 2] + math.pi, 2 * math.pi) - math.pi
        ch_ = pr["chol"][None]  # [1,F,nk,3,3]
        # (delta - mu)^T U, three products summed (no batch of tiny matrix products)
        y = diff[..., 0, None] * ch_[..., 0, :] + diff[..., 1, None] * ch_[..., 1, :] + diff[..., 2, None] * ch_[..., 2, :]
        nll = 0.5 * (y * y).sum(-1) - pr["logc"][None]
        kstar = torch.argmin(nll, dim=-1)  # [B,F]
        ysel = torch.gather(y, 2, kstar[..., None, None].expand(-1, -1, 1, 3))[:, :, 0]  # [B,F,3]
        U = pr["chol"][torch.arange(F)[None].expand(B, -1), kstar]  # [B,F,3,3]
        near = (torch.sqrt(dx * dx + dz * dz) < pr["rmax"][None]).to(dtype)
        r = sqb * ysel * near[..., None]
        # U^T d delta / d (x, z, theta): d delta / d(x, z, theta) has rows (-c, s, -ez),
        # (-s, -c, ex), (0, 0, -1); the other parameters do not move delta
        u0, u1, u2 = U[..., 0, :], U[..., 1, :], U[..., 2, :]  # [B,F,3] (rows c of U, over d)
        c_, s_ = c[..., None], s[..., None]
        j0 = -(u0 * c_ + u1 * s_)
        j1 = u0 * s_ - u1 * c_
        j2 = u1 * ex[..., None] - u0 * ez[..., None] - u2
        w_ = sqb * near[..., None, None]
        Jr = torch.cat([w_ * torch.stack([j0, j1, j2], -1), torch.zeros(B, F, 3, model.P - 3, dtype=dtype)], -1)
        return r.reshape(B, F * 3), Jr.reshape(B, F * 3, model.P)

    locks = candidates.locked
    lk = np.zeros((n, model.P), bool)
    lk[:, 3], lk[:, 2] = locks[:, 0], locks[:, 1]  # scale, azimuth
    free_all = _free_mask(n, model.P, lk)

    regw = model.reg_weights(a1, a2)

    def make_fun(maps):
        framed = torch.nn.functional.pad(maps, (1, 1, 1, 1))

        def fun(params, rows=None, jac=True):
            uv, depth, ctx, _ = model.project_ctx(params, jac=jac)
            val, g = _bilinear(maps, sc, of, uv, ch, grad=jac, framed=framed)
            front = depth > 1e-6
            val = torch.where(front, val, torch.zeros_like(val))
            parts_r, parts_J = [1.0 - val], []
            if jac:
                g = torch.where(front[..., None], g, torch.zeros_like(g))
                duv = ctx["duv"]  # [B,K,2,3]
                D = -(g[..., 0, None] * duv[..., 0, :] + g[..., 1, None] * duv[..., 1, :])  # [B,K,3]
                parts_J.append(model.chain(D[:, :, None, :], ctx)[:, :, 0, :])  # [B,K,P]
            if pr is not None:
                r3, J3 = prior_terms(params)
                parts_r.append(r3)
                parts_J.append(J3)
            valid = torch.isfinite(params).all(-1) & (params[:, 3] > 0)
            r = torch.cat(parts_r, 1) if len(parts_r) > 1 else parts_r[0]
            if not jac:
                return r, None, valid
            return r, (torch.cat(parts_J, 1) if len(parts_J) > 1 else parts_J[0]), valid

        return fun

    def loss(params):
        r, _, valid = make_fun(maps0)(params, None, False)
        rr = regw[0] * (params - regw[1])
        return torch.where(valid, (r * r).sum(-1) + (rr * rr).sum(-1), torch.full_like(r[:, 0], math.inf)).numpy()

    params = np.concatenate(
        [candidates.poses, candidates.p[:, : obj.n_shape]], 1
    )
    p_all = torch.as_tensor(params, dtype=dtype)
    levels = [_blur(maps0, float(b)) for b in config.blur] or [maps0]
    ms = config.refine_max_step
    max_step = torch.tensor([ms[0], ms[0], math.radians(ms[1]), ms[2]] + [ms[3]] * obj.n_shape, dtype=dtype)
    bounds_all = None
    if config.refine_radius is not None:
        rm, rd = config.refine_radius
        w = torch.full((model.P,), math.inf, dtype=dtype)
        w[0] = w[1] = rm
        w[2] = math.radians(rd)
        bounds_all = (p_all - w, p_all + w)
    rows = np.arange(n)  # the candidates still refined
    p = p_all
    between = filter and config.level_merge is not None and len(levels) > 1
    with _threads(config.threads):
        for li, m in enumerate(levels):
            outs, costs = [], []
            for lo in range(0, len(rows), config.chunk):
                rr = rows[lo : lo + config.chunk]
                # every multiplier 1 where nothing is locked (exact)
                fr = free_all[rr] if lk[rr].any() else None
                bounds = None if bounds_all is None else (bounds_all[0][rr], bounds_all[1][rr])
                pc, cc, _ = _lm(make_fun(m), p[lo : lo + config.chunk], config.refine_iters, max_step=max_step,
                                bounds=bounds, reg=regw, free=fr, ftol=config.lm_ftol, lam_stop=config.lm_lam_stop)
                outs.append(pc)
                costs.append(cc)
            p = torch.cat(outs)
            if between and li < len(levels) - 1:
                keep = _level_survivors(p.numpy(), torch.cat(costs).numpy(), config, obj.azimuth_symmetry)
                rows, p = rows[keep], p[keep]
    L = loss(p)
    P_ = p.numpy()
    L_init, source = candidates.L_init, candidates.source
    if len(rows) < n:
        L_init, source, locks_r = L_init[rows], source[rows], locks[rows]
    else:
        locks_r = locks
    if filter and config.keep_unrefined:
        # the unrefined pair fits compete too: in crowded images the refinement of a chair seen
        # by few keypoints can walk onto a neighbour's peaks, losing its only good hypothesis
        L0 = loss(p_all)
        P_ = np.concatenate([P_, params])
        L = np.concatenate([L, L0])
        L_init = np.concatenate([L_init, candidates.L_init])
        source = np.concatenate([source, candidates.source])
        locks_r = np.concatenate([locks_r, locks])
    locks = locks_r
    res = _make(obj, model, P_, L=L, L_init=L_init, source=source, locked=locks)
    if not filter:
        return res
    ok = np.isfinite(L) & (L < config.tau(K))
    ok &= (P_[:, 3] > config.scale_range[0]) & (P_[:, 3] < config.scale_range[1])
    res = res.select(ok)
    return _merge(res, config, obj.azimuth_symmetry, peaks if config.cap_explain_px is not None else None)

