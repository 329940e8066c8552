"""The fitting kernel: batched Levenberg-Marquardt in torch with analytic Jacobians.

Every pair and start (stage 1) and every candidate (stage 2) is solved together: the template
keypoints' projection with its Jacobian (:class:`_Model`: derivatives by the world points,
chained to the parameters in closed form), bilinear sampling of the maps with its gradient
(:func:`_bilinear`), the regulariser's diagonal in closed form, float64 throughout. A problem
stops once its steps stop paying (``CandidateConfig.lm_ftol``), so a batch costs what its
slowest problems need (:func:`_lm`). :func:`solve_pairs` is stage 1's batched
``L_init`` solve, :func:`reference_pair_fit` the slow scipy reference.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from scipy.optimize import least_squares

from seethrough_pgm.candidates.config import CandidateConfig
from seethrough_pgm.candidates.record import Candidates
from seethrough_pgm.world.geometry import object_to_world

if TYPE_CHECKING:  # pragma: no cover
    from seethrough_pgm.objects import ObjectClass
    from seethrough_pgm.world.camera import Camera

__all__ = ["reference_pair_fit", "solve_pairs"]

#: The default configuration (the functions' default argument).
_DEFAULTS = CandidateConfig()


class _Model:
    """Projection of template keypoints with analytic Jacobians (torch, batched)."""

    def __init__(self, template, camera: Camera, dtype) -> None:
        self.torch = torch
        self.dtype = dtype
        self.mean = torch.tensor(np.array(template.mean_), dtype=dtype)  # [K,3]
        self.basis = torch.tensor(np.array(template.basis_), dtype=dtype)  # [k,K,3]
        self.k = int(template.n_components_)
        self.P = 4 + self.k
        self.Rc = torch.tensor(np.array(camera.R), dtype=dtype)
        self.tc = torch.tensor(np.array(camera.t), dtype=dtype)
        self.Kc = torch.tensor(np.array(camera.K), dtype=dtype)
        self.W = float(camera.width)
        # world point -> homogeneous pixel: K (R X + t)
        self.M = self.Kc @ self.Rc
        self.m0 = self.Kc @ self.tc
        self._basis_t = self.basis.permute(1, 2, 0).contiguous()  # [K,3,k]
        self._basis_flat = self.basis.reshape(self.k, -1)  # [k, K*3]

    def gather(self, idx):
        """Per-problem template rows of keypoints ``idx [B,J]``: ``(mean [B,J,3], basis [B,J,3,k])``
        (what :meth:`project` would gather at every call)."""
        return self.mean[idx], self._basis_t[idx]

    def keypoints(self, params, idx=None, pre=None):
        """Object-frame template keypoints ``[B,J,3]`` and basis ``[B|1,J,3,k]``."""
        p = params[:, 4:]
        if idx is None and pre is None:
            ko = self.mean[None] + (p @ self._basis_flat).reshape(len(p), -1, 3)
            return ko, self._basis_t[None]
        mean, basis = pre if pre is not None else self.gather(idx)
        ko = mean + (basis @ p[:, None, :, None])[..., 0]
        return ko, basis

    def project(self, params, idx=None, jac: bool = True, pre=None):
        """Pixels ``uv [B,J,2]``, camera depth ``[B,J]``, Jacobian ``[B,J,2,P]``, world points.

        ``pre``: :meth:`gather` of ``idx``, computed once for many calls."""
        uv, depth, ctx, Xw = self.project_ctx(params, idx, pre, jac)
        if not jac:
            return uv, depth, None, Xw
        return uv, depth, self.chain(ctx["duv"], ctx), Xw

    def project_ctx(self, params, idx=None, pre=None, jac: bool = True):
        """:meth:`project` with, in place of the Jacobian, what :meth:`chain` needs (``None``
        without ``jac``)."""
        x, z, th, s = params[:, 0], params[:, 1], params[:, 2], params[:, 3]
        ko, basis = self.keypoints(params, idx, pre)
        c, sn = torch.cos(th)[:, None], torch.sin(th)[:, None]
        so = s[:, None]
        k0, k1, k2 = ko[..., 0], ko[..., 1], ko[..., 2]
        rk0 = c * k0 + sn * k2  # R k
        rk2 = -sn * k0 + c * k2
        Xw = torch.stack([so * rk0 + x[:, None], so * k1, so * rk2 + z[:, None]], -1)
        uvw = Xw @ self.M.T + self.m0
        depth = uvw[..., 2]
        safe = torch.where(depth > 1e-6, depth, torch.ones_like(depth))
        uv = uvw[..., :2] / safe[..., None]
        if not jac:
            return uv, depth, None, Xw
        # d uv / d Xw = (M[:2] - uv M[2]) / w
        duv = (self.M[:2] - uv[..., None] * self.M[2]) / safe[..., None, None]  # [B,J,2,3]
        ctx = {"duv": duv, "c": c, "sn": sn, "so": so, "rk0": rk0, "rk2": rk2, "k1": k1, "basis": basis}
        return uv, depth, ctx, Xw

    def chain(self, D, ctx):
        """``D [B,J,R,3]`` (derivatives of ``R`` residuals per keypoint by its world point) to
        ``[B,J,R,P]`` (by the parameters)."""
        D0, D1, D2 = D[..., 0], D[..., 1], D[..., 2]  # [B,J,R]
        c, sn, so = ctx["c"][..., None], ctx["sn"][..., None], ctx["so"][..., None]  # [B,1,1]
        rk0, rk2, k1 = ctx["rk0"][..., None], ctx["rk2"][..., None], ctx["k1"][..., None]  # [B,J,1]
        cols = [D0, D2, so * (D0 * rk2 - D2 * rk0), D0 * rk0 + D1 * k1 + D2 * rk2]
        J = torch.stack(cols, -1)
        if not self.k:
            return J
        # shape: s (R_y b)^T D per basis vector
        E = torch.stack([D0 * c - D2 * sn, D1, D0 * sn + D2 * c], -1)  # [B,J,R,3]
        basis = ctx["basis"]
        if basis.shape[0] == 1:
            # one basis for the whole batch (every keypoint): a GEMM per keypoint, not B tiny ones
            Jp = so[..., None] * torch.einsum("bjrc,jck->bjrk", E, basis[0])
        else:
            Jp = so[..., None] * (E @ basis)  # [B,J,R,k]
        return torch.cat([J, Jp], -1)

    def reg_weights(self, alpha1: float, alpha2: float):
        """``(w [P], c [P])``: the regulariser's residuals are ``w (params - c)``."""
        w = torch.zeros(self.P, dtype=self.dtype)
        w[3] = math.sqrt(alpha1)
        w[4:] = math.sqrt(alpha2)
        c = torch.zeros(self.P, dtype=self.dtype)
        c[3] = 1.0
        return w, c


class _threads:
    """Temporarily set torch's intra-op thread count."""

    def __init__(self, n: int) -> None:
        self.n = int(n)

    def __enter__(self):
        self.old = torch.get_num_threads()
        if self.n != self.old:
            torch.set_num_threads(self.n)
        return self

    def __exit__(self, *exc) -> None:
        if torch.get_num_threads() != self.old:
            torch.set_num_threads(self.old)


def _lm(fun, params, iters: int, lam0: float = 1e-2, max_step=None, bounds=None, *, reg=None, free=None,
        ftol: float | None = None, lam_stop: float = math.inf, prune=None):
    """Batched Levenberg-Marquardt: ``fun(params, rows, jac) -> (r [b,R], J [b,R,P], valid [b])``.

    Minimises ``|r|^2 + |w (params - c)|^2`` (``reg = (w [P], c [P])``, optional: a diagonal
    regulariser, handled in closed form). Marquardt damping ``J^T J + lam diag(J^T J)`` per
    problem; a step is taken only where the cost decreases, otherwise ``lam`` grows.
    ``max_step [P]`` (optional) bounds each parameter's step (the whole step is scaled down):
    on nearly flat maps a Gauss-Newton step is huge and can jump to another object's keypoints.
    ``bounds = (lo [B,P], hi [B,P])`` (optional) keeps every iterate inside a box (projected
    steps). ``free [B,P]`` (optional, 0 or 1) multiplies the Jacobian's columns: a 0 keeps a
    parameter at its start. Returns ``(params, cost, valid)``.

    ``fun`` evaluates the problems ``rows`` (indices into the batch; ``None``: all of them) at
    ``params [b, P]``, without the Jacobian (``J`` may be ``None``) where ``jac`` is false: the
    last iterate needs none. With ``ftol`` a problem stops (its iterate is final) once a step
    lowers its cost by at most ``ftol`` times the cost, or once a failed step takes ``lam``
    past ``lam_stop``; the others go on, so a batch costs what its slowest problems need.
    ``ftol=None``: every problem takes ``iters`` iterations.

    ``prune = (k, drop)`` (optional): after every ``k``-th iteration, ``drop(params, cost,
    rows) -> bool [b]`` (``rows``: the batch indices of the active problems, ``None``: all)
    names active problems to give up; they stop there with ``cost`` inf and ``valid`` false.
    """
    P = params.shape[1]
    if reg is not None:
        w, c0 = reg
    fr = free

    def total(r, p):
        cst = (r * r).sum(-1)
        if reg is not None:
            rr = w * (p - c0)
            cst = cst + (rr * rr).sum(-1)
        return cst

    r, J, valid = fun(params, None, True)
    if fr is not None:
        J = J * fr[:, None, :]
    cost = torch.where(valid, total(r, params), torch.full_like(r[:, 0], math.inf))
    lam = torch.full_like(cost, lam0)
    eps = torch.full((P,), 1e-6, dtype=params.dtype)
    rows = None  # the active problems (None: all)
    out_p, out_c, out_v = params.clone(), cost.clone(), valid.clone()
    lo_b = hi_b = None
    if bounds is not None:
        lo_b, hi_b = bounds
    done = None
    for it in range(iters):
        step, info = _damped_step(J, r, params, lam, eps, w if reg is not None else None,
                                  c0 if reg is not None else None, fr)
        ok = (info == 0) & torch.isfinite(step).all(-1)
        if max_step is not None:
            ratio = (step.abs() / max_step).amax(-1)
            step = step / torch.clamp(ratio, min=1.0)[:, None]
        newp = params + torch.where(ok[:, None], step, torch.zeros_like(step))
        if lo_b is not None:
            newp = torch.minimum(torch.maximum(newp, lo_b), hi_b)
        last = it == iters - 1
        r2, J2, v2 = fun(newp, rows, not last)
        c2 = torch.where(v2, total(r2, newp), torch.full_like(cost, math.inf))
        better = ok & (c2 < cost)
        done = None
        if ftol is not None:
            # (a first finite cost is no convergence)
            done = (better & torch.isfinite(cost) & (cost - c2 <= ftol * cost)) | (~better & (lam * 4.0 > lam_stop))
        params = torch.where(better[:, None], newp, params)
        valid = torch.where(better, v2, valid)
        cost = torch.where(better, c2, cost)
        if last:
            break
        if fr is not None:
            J2 = J2 * fr[:, None, :]
        r = torch.where(better[:, None], r2, r)
        J = torch.where(better[:, None, None], J2, J)
        lam = torch.where(better, lam * 0.3, lam * 4.0).clamp(1e-7, 1e7)
        if prune is not None and (it + 1) % prune[0] == 0:
            drop = torch.as_tensor(prune[1](params, cost, rows), dtype=torch.bool)
            if bool(drop.any()):
                cost = torch.where(drop, torch.full_like(cost, math.inf), cost)
                valid = valid & ~drop
                done = drop if ftol is None else done | drop
        if (ftol is not None or prune is not None) and done is not None and bool(done.any()):
            fin = torch.nonzero(done)[:, 0]
            at = fin if rows is None else rows[fin]
            out_p[at], out_c[at], out_v[at] = params[fin], cost[fin], valid[fin]
            keep = torch.nonzero(~done)[:, 0]
            if len(keep) == 0:
                return out_p, out_c, out_v
            rows = keep if rows is None else rows[keep]
            params, cost, valid, lam, r, J = params[keep], cost[keep], valid[keep], lam[keep], r[keep], J[keep]
            if fr is not None:
                fr = free[rows]
            if lo_b is not None:
                lo_b, hi_b = bounds[0][rows], bounds[1][rows]
    if rows is None:
        return params, cost, valid
    out_p[rows], out_c[rows], out_v[rows] = params, cost, valid
    return out_p, out_c, out_v


def _damped_step(J, r, params, lam, eps, w=None, c0=None, free=None):
    """The Marquardt step ``-(A)^-1 g`` of :func:`_lm`, ``A = J^T J + diag(D)`` with the
    regulariser ``w`` (columns ``free``) and the damping ``lam (diag(J^T J) + w^2 + eps)`` in
    ``D``; ``(step [b,P], info [b])`` (info 0: solved).

    With fewer residuals than parameters (``R < P``: the pair fits' 4 against 13) the
    Woodbury identity solves ``R x R`` systems, ``A^-1 = D^-1 - D^-1 J^T (I + J D^-1 J^T)^-1 J
    D^-1``, and ``J^T J`` is never formed; otherwise ``A`` is formed and solved directly."""
    R, P = J.shape[1], J.shape[2]
    g = (J * r[..., None]).sum(1)  # J^T r
    colsq = (J * J).sum(1)  # diag(J^T J)
    if w is not None:
        wf = w if free is None else w * free
        w2 = wf * wf
        g = g + w2 * (params - c0)
        d0 = colsq + w2
    else:
        w2 = None
        d0 = colsq
    damp = lam[:, None] * (d0 + eps)
    if R < P:
        D = damp if w2 is None else damp + w2
        Di = 1.0 / D
        JD = J * Di[:, None, :]
        S = JD @ J.transpose(1, 2)
        S.diagonal(dim1=1, dim2=2).add_(1.0)
        u = (JD * g[:, None, :]).sum(-1)  # J D^-1 g
        y, info = torch.linalg.solve_ex(S, u)
        return Di * ((J * y[..., None]).sum(1) - g), info
    A = J.transpose(1, 2) @ J
    d = torch.diagonal(A, dim1=1, dim2=2)
    if w2 is not None:
        d.add_(w2)
    d.add_(damp)
    return torch.linalg.solve_ex(A, -g)


def _bilinear(maps, scale, offset, uv, ch, grad: bool = True, *, framed=None):
    """Sample ``maps [C,h,w]`` at image points ``uv [B,J,2]`` of channels ``ch [J]``.

    Returns values ``[B,J]`` and gradients with respect to image ``(u, v)``, ``[B,J,2]`` (``None``
    without ``grad``); zero outside the map. ``framed``: the maps inside a one-pixel zero
    border (``torch.nn.functional.pad(maps, (1, 1, 1, 1))``), made here when not given.
    """
    C, h, w = maps.shape
    mx = uv[..., 0] * scale[0] + offset[0]
    my = uv[..., 1] * scale[1] + offset[1]
    fin = torch.isfinite(mx) & torch.isfinite(my)
    mx = torch.where(fin, mx, torch.full_like(mx, -10.0))
    my = torch.where(fin, my, torch.full_like(my, -10.0))
    x0f, y0f = torch.floor(mx), torch.floor(my)
    fx, fy = mx - x0f, my - y0f
    x0, y0 = x0f.long(), y0f.long()
    # one gather of the four taps from the maps framed by a zero border (a tap outside the map
    # lands on the border: zero, as before)
    flat = (framed if framed is not None else torch.nn.functional.pad(maps, (1, 1, 1, 1))).reshape(-1)
    w2, h2 = w + 2, h + 2
    xi = x0.clamp(-1, w) + 1
    yi = y0.clamp(-1, h) + 1
    xj = (x0 + 1).clamp(-1, w) + 1
    yj = (y0 + 1).clamp(-1, h) + 1
    base = ch[None].expand_as(x0) * h2
    r0, r1 = (base + yi) * w2, (base + yj) * w2
    v = flat[torch.stack([r0 + xi, r0 + xj, r1 + xi, r1 + xj], -1)]
    v00, v01, v10, v11 = v.unbind(-1)
    top = v00 * (1 - fx) + v01 * fx
    bot = v10 * (1 - fx) + v11 * fx
    val = top * (1 - fy) + bot * fy
    zero = torch.zeros((), dtype=maps.dtype)
    if not grad:
        return torch.where(fin, val, zero), None
    gx = ((v01 - v00) * (1 - fy) + (v11 - v10) * fy) * scale[0]
    gy = (bot - top) * scale[1]
    return torch.where(fin, val, zero), torch.stack([torch.where(fin, gx, zero), torch.where(fin, gy, zero)], -1)


def _blur(maps, sigma: float):
    if sigma <= 0:
        return maps
    r = max(1, int(math.ceil(3 * sigma)))
    x = torch.arange(-r, r + 1, dtype=maps.dtype)
    g = torch.exp(-0.5 * (x / sigma) ** 2)
    g = g / g.sum()
    C = maps.shape[0]
    m = maps[None]
    m = torch.nn.functional.conv2d(torch.nn.functional.pad(m, (r, r, 0, 0)), g.view(1, 1, 1, -1).expand(C, 1, 1, -1), groups=C)
    m = torch.nn.functional.conv2d(torch.nn.functional.pad(m, (0, 0, r, r)), g.view(1, 1, -1, 1).expand(C, 1, -1, 1), groups=C)
    # renormalise so a unit Gaussian peak stays near 1 after blurring (keeps residual scale)
    peak0 = maps.amax(dim=(1, 2))
    peak1 = m[0].amax(dim=(1, 2))
    ratio = torch.where(peak1 > 0, peak0 / peak1.clamp_min(1e-12), torch.ones_like(peak1))
    return m[0] * ratio[:, None, None]


def solve_pairs(
    obj: ObjectClass,
    camera: Camera,
    q: np.ndarray,
    kp: np.ndarray,
    starts: np.ndarray,
    config: CandidateConfig = _DEFAULTS,
    _model: Any = None,
    *,
    lock: np.ndarray | None = None,
    groups: np.ndarray | None = None,
    period: float = 2 * math.pi,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve many pair problems ``L_init`` at once (batched Levenberg-Marquardt in torch).

    Parameters
    ----------
    q : ndarray [N, 2, 2]
        Image points (pixels) of each problem's two keypoints.
    kp : ndarray [N, 2] of int
        Their keypoint indices in the class.
    starts : ndarray [N, 4 + k]
        Initial ``(x, z, theta, s, p...)``.
    lock : ndarray [N, 4 + k] of bool, optional
        Parameters that stay at their start (the scale of depth hypotheses, the pose of
        azimuth hypotheses).
    groups : ndarray [N] of int, optional
        Problems of one group (the starts of one pair) converge to few minima: with
        ``config.lm_prune_iter``, after that many iterations a problem closer than
        ``lm_prune_frac`` times (``distinct_m``, ``distinct_deg``) to a cheaper one of its
        group gives up (cost inf); the distinct-minima test would drop it anyway. Azimuths are
        compared modulo ``period``.

    Returns
    -------
    params : ndarray [N, 4 + k]
    cost : ndarray [N]
        ``L_init`` at the solution; inf where a keypoint ends behind the camera.
    """
    dtype = torch.float64
    model = _model or _Model(obj.template, camera, dtype)
    q_t = torch.as_tensor(np.asarray(q, dtype=np.float64))
    idx_t = torch.as_tensor(np.asarray(kp, dtype=np.int64))
    p0 = torch.as_tensor(np.asarray(starts, dtype=np.float64))
    free_t = _free_mask(len(p0), model.P, lock) if lock is not None else None
    W = model.W
    a1, a2 = config.alpha1, config.alpha2
    regw = model.reg_weights(a1, a2)
    out_p, out_c = [], []
    for lo in range(0, len(p0), config.chunk):
        sl = slice(lo, lo + config.chunk)
        qq = q_t[sl]
        pre = model.gather(idx_t[sl])
        fr = free_t[sl] if free_t is not None else None

        cache: dict = {}

        def fun(params, rows=None, jac=True, qq=qq, pre=pre, cache=cache):
            if rows is not None:
                # the active rows change only when some problems stop: gather once per change
                if cache.get("rows") is not rows:
                    cache.update(rows=rows, qq=qq[rows], pre=(pre[0][rows], pre[1][rows]))
                qq, pre = cache["qq"], cache["pre"]
            uv, depth, J, _ = model.project(params, None, jac=jac, pre=pre)
            r = ((uv - qq) / W).reshape(len(params), 4)
            valid = (depth > 1e-3).all(-1)
            if not jac:
                return r, None, valid
            return r, (J / W).reshape(len(params), 4, model.P), valid

        prune = None
        if groups is not None and config.lm_prune_iter is not None:
            gg = np.asarray(groups, dtype=np.int64)[sl]
            dist = config.lm_prune_frac * config.distinct_m
            rad = math.radians(config.lm_prune_frac * config.distinct_deg)

            def drop(params, cost, rows, gg=gg, dist=dist, rad=rad):
                g = gg if rows is None else gg[rows.numpy()]
                return _close_to_cheaper(params.numpy(), cost.numpy(), g, dist, rad, period)

            prune = (int(config.lm_prune_iter), drop)
        with _threads(config.threads):
            p_opt, cost, valid = _lm(fun, p0[sl], config.init_iters, reg=regw, free=fr,
                                     ftol=config.lm_ftol, lam_stop=config.lm_lam_stop, prune=prune)
        out_p.append(p_opt)
        out_c.append(torch.where(valid, cost, torch.full_like(cost, math.inf)))
    if not out_p:
        return np.zeros((0, model.P)), np.zeros(0)
    return torch.cat(out_p).numpy(), torch.cat(out_c).numpy()


def _close_to_cheaper(params: np.ndarray, cost: np.ndarray, groups: np.ndarray, dist: float, rad: float,
                      period: float) -> np.ndarray:
    """``[b]`` bool: problems whose floor position lies within ``dist`` and azimuth within
    ``rad`` (modulo ``period``) of a problem of the same group with a lower cost (ties: the
    earlier row); problems with an infinite cost are never dropped nor drop others."""
    n = len(cost)
    out = np.zeros(n, bool)
    fin = np.isfinite(cost)
    if fin.sum() < 2:
        return out
    idx = np.flatnonzero(fin)
    o = idx[np.lexsort((idx, cost[idx], groups[idx]))]
    g = groups[o]
    first = np.r_[0, np.flatnonzero(np.diff(g)) + 1]
    cnt = np.diff(np.r_[first, len(o)])
    pos = np.arange(len(o)) - np.repeat(first, cnt)
    slot = np.full((len(first), int(cnt.max())), -1, np.int64)  # [groups, members], cheapest first
    slot[np.repeat(np.arange(len(first)), cnt), pos] = o
    ok = slot >= 0
    s = np.where(ok, slot, 0)
    x, z, th = params[s, 0], params[s, 1], params[s, 2]
    close = (np.hypot(x[:, :, None] - x[:, None], z[:, :, None] - z[:, None]) < dist) & (
        np.abs(_wrap_period(th[:, :, None] - th[:, None], period)) < rad)
    close &= ok[:, :, None] & ok[:, None] & np.tril(np.ones(close.shape[1:], bool), k=-1)
    dup = close.any(-1)
    out[slot[ok & dup]] = True
    return out


def _free_mask(n: int, P: int, lock=None):
    """``[n, P]`` multiplier of Jacobian columns: 0 on every parameter marked in ``lock [n, P]``
    (the LM then cannot move it)."""
    free = torch.ones(n, P, dtype=torch.float64)
    if lock is not None:
        lk = np.asarray(lock, dtype=bool)
        if lk.shape != (n, P):
            raise ValueError(f"lock has shape {lk.shape}, expected {(n, P)}")
        free[torch.as_tensor(lk)] = 0.0
    return free


def reference_pair_fit(
    obj: ObjectClass,
    camera: Camera,
    q: np.ndarray,
    kp: Sequence[int],
    start: np.ndarray,
    config: CandidateConfig = _DEFAULTS,
) -> tuple[np.ndarray, float]:
    """One pair's ``L_init`` solved by ``scipy.optimize.least_squares`` (the slow reference).

    Parameters
    ----------
    q : ndarray [2, 2]
        The two image points (pixels).
    kp : (int, int)
        Their keypoint indices in the class.
    start : ndarray [4 + k]
        Initial ``(x, z, theta, s, p...)``.

    Returns
    -------
    params : ndarray [4 + k]
    cost : float
        ``L_init`` at the solution.
    """
    tpl = obj.template
    kp = list(kp)
    q = np.asarray(q, dtype=np.float64)
    W = float(camera.width)
    a1, a2 = math.sqrt(config.alpha1), math.sqrt(config.alpha2)

    def res(v):
        k3 = tpl.inverse_transform(v[4:])[kp]
        uv = camera.project(object_to_world(k3, v[0], v[1], v[2], v[3]))
        r = ((uv - q) / W).ravel()
        r = np.where(np.isfinite(r), r, 10.0)
        return np.concatenate([r, [a1 * (v[3] - 1.0)], a2 * v[4:]])

    sol = least_squares(res, np.asarray(start, dtype=np.float64), method="lm", xtol=1e-10, ftol=1e-10)
    return sol.x, float(np.sum(sol.fun**2))


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _wrap_period(a, period: float):
    """Angles wrapped to ``[-period/2, period/2)``."""
    return (np.asarray(a) + period / 2) % period - period / 2


def _make(obj, model, params: np.ndarray, L, L_init, source, locked=None) -> Candidates:
    n = len(params)
    if n == 0:
        return Candidates.empty(obj.name, obj.n_keypoints, obj.n_shape)
    uv, depth, _, Xw = model.project(torch.as_tensor(params, dtype=model.dtype), None, jac=False)
    uv = uv.numpy()
    uv[depth.numpy() <= 1e-6] = np.nan
    return Candidates(
        cls=np.full(n, obj.name), x=params[:, 0], z=params[:, 1], theta=_wrap(params[:, 2]),
        scale=params[:, 3], p=params[:, 4:], keypoints_2d=uv, keypoints_3d=Xw.numpy(),
        L=L, L_init=L_init, source=source, locked=locked,
    )

