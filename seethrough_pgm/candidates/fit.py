"""The fitting kernel: batched Levenberg-Marquardt in torch with analytic Jacobians.

Every pair and start (stage 1) and every candidate (stage 2) is solved together: the template
keypoints' projection with its Jacobian (:class:`_Model`), bilinear sampling of the maps with
its gradient (:func:`_bilinear`), float64 throughout. :func:`solve_pairs` is stage 1's batched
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

    def keypoints(self, params, idx=None):
        """Object-frame template keypoints ``[B,J,3]`` and basis ``[B,J,k,3]``."""
        torch = self.torch
        p = params[:, 4:]
        if idx is None:
            mean = self.mean[None]  # [1,K,3]
            basis = self.basis.permute(1, 0, 2)[None]  # [1,K,k,3]
        else:
            mean = self.mean[idx]  # [B,J,3]
            basis = self.basis.permute(1, 0, 2)[idx]  # [B,J,k,3]
        ko = mean + torch.einsum("bk,bjkc->bjc", p, basis.expand(p.shape[0], -1, -1, -1))
        return ko, basis

    def project(self, params, idx=None, jac: bool = True):
        """Pixels ``uv [B,J,2]``, camera depth ``[B,J]``, Jacobian ``[B,J,2,P]``, world points."""
        torch = self.torch
        B = params.shape[0]
        x, z, th, s = params[:, 0], params[:, 1], params[:, 2], params[:, 3]
        ko, basis = self.keypoints(params, idx)
        c, sn = torch.cos(th)[:, None], torch.sin(th)[:, None]
        so = s[:, None]
        k0, k1, k2 = ko[..., 0], ko[..., 1], ko[..., 2]
        rk0 = c * k0 + sn * k2  # R k
        rk2 = -sn * k0 + c * k2
        Xw = torch.stack([so * rk0 + x[:, None], so * k1, so * rk2 + z[:, None]], -1)
        Xc = Xw @ self.Rc.T + self.tc
        uvw = Xc @ self.Kc.T
        depth = uvw[..., 2]
        safe = torch.where(depth > 1e-6, depth, torch.ones_like(depth))
        uv = uvw[..., :2] / safe[..., None]
        if not jac:
            return uv, depth, None, Xw
        # d uv / d Xc = (K[:2] - uv K[2]) / w ; then @ Rc
        Kr = self.Kc[:2][None, None] - uv[..., None] * self.Kc[2][None, None, None]  # [B,J,2,3]
        duv_dXw = (Kr / safe[..., None, None]) @ self.Rc  # [B,J,2,3]
        J_ = params.shape[1]
        dX = torch.zeros(B, ko.shape[1], 3, self.P, dtype=self.dtype)
        dX[..., 0, 0] = 1.0
        dX[..., 2, 1] = 1.0
        dX[..., 0, 2] = so * (-sn * k0 + c * k2)
        dX[..., 2, 2] = so * (-c * k0 - sn * k2)
        dX[..., 0, 3] = rk0
        dX[..., 1, 3] = k1
        dX[..., 2, 3] = rk2
        if self.k:
            b0, b1, b2 = basis[..., 0], basis[..., 1], basis[..., 2]  # [B,J,k]
            cc, ss, s3 = c[..., None], sn[..., None], so[..., None]
            dX[..., 0, 4:] = s3 * (cc * b0 + ss * b2)
            dX[..., 1, 4:] = s3 * b1.expand(B, -1, -1)
            dX[..., 2, 4:] = s3 * (-ss * b0 + cc * b2)
        del J_
        return uv, depth, duv_dXw @ dX, Xw

    def reg(self, params, alpha1: float, alpha2: float, jac: bool = True):
        """Regulariser residuals ``[B, 1 + k]`` and their Jacobian ``[B, 1 + k, P]`` (``None``
        without ``jac``)."""
        torch = self.torch
        B = params.shape[0]
        r = torch.cat([math.sqrt(alpha1) * (params[:, 3:4] - 1.0), math.sqrt(alpha2) * params[:, 4:]], 1)
        if not jac:
            return r, None
        J = torch.zeros(B, 1 + self.k, self.P, dtype=self.dtype)
        J[:, 0, 3] = math.sqrt(alpha1)
        if self.k:
            J[:, 1:, 4:] = math.sqrt(alpha2) * torch.eye(self.k, dtype=self.dtype)
        return r, J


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


def _lm(fun, params, iters: int, lam0: float = 1e-2, max_step=None, bounds=None):
    """Batched Levenberg-Marquardt: ``fun(params, jac=True) -> (r [B,R], J [B,R,P], valid [B])``.

    Marquardt damping ``J^T J + lam diag(J^T J)`` per problem; a step is taken only where the
    cost decreases, otherwise ``lam`` grows. ``max_step [P]`` (optional) bounds each
    parameter's step (the whole step is scaled down): on nearly flat maps a Gauss-Newton step
    is huge and can jump to another object's keypoints. ``bounds = (lo [B,P], hi [B,P])``
    (optional) keeps every iterate inside a box (projected steps). Returns
    ``(params, cost, valid)``. ``fun`` is asked for no Jacobian (``jac=False``, ``J`` may be
    ``None``) where none is needed: the last iterate's.
    """
    r, J, valid = fun(params)
    cost = torch.where(valid, (r * r).sum(-1), torch.full_like(r[:, 0], math.inf))
    lam = torch.full_like(cost, lam0)
    P = params.shape[1]
    eps = torch.full((P,), 1e-6, dtype=params.dtype)
    for it in range(iters):
        Jt = J.transpose(1, 2)
        JtJ = Jt @ J
        g = (Jt @ r[..., None])[..., 0]
        # J^T J + lam (diag(J^T J) + 1e-6 I), the damping added on the diagonal only
        A = JtJ.clone()
        d = torch.diagonal(A, dim1=1, dim2=2)
        d.copy_(d + lam[:, None] * (d + eps))
        step, info = torch.linalg.solve_ex(A, -g)
        ok = (info == 0) & torch.isfinite(step).all(-1)
        if max_step is not None:
            ratio = (step.abs() / max_step).amax(-1)
            step = step / torch.clamp(ratio, min=1.0)[:, None]
        newp = params + torch.where(ok[:, None], step, torch.zeros_like(step))
        if bounds is not None:
            newp = torch.minimum(torch.maximum(newp, bounds[0]), bounds[1])
        last = it == iters - 1
        r2, J2, v2 = fun(newp, jac=not last)
        c2 = torch.where(v2, (r2 * r2).sum(-1), torch.full_like(cost, math.inf))
        better = ok & (c2 < cost)
        params = torch.where(better[:, None], newp, params)
        valid = torch.where(better, v2, valid)
        cost = torch.where(better, c2, cost)
        if last:
            break
        r = torch.where(better[:, None], r2, r)
        J = torch.where(better[:, None, None], J2, J)
        lam = torch.where(better, lam * 0.3, lam * 4.0).clamp(1e-7, 1e7)
    return params, cost, valid


def _bilinear(maps, scale, offset, uv, ch, grad: bool = True):
    """Sample ``maps [C,h,w]`` at image points ``uv [B,J,2]`` of channels ``ch [J]``.

    Returns values ``[B,J]`` and gradients with respect to image ``(u, v)``, ``[B,J,2]`` (``None``
    without ``grad``); zero outside the map.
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
    flat = maps.reshape(-1)
    chb = ch[None].expand_as(x0)

    def tap(yy, xx):
        ok = (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
        idx = (chb * h + yy.clamp(0, h - 1)) * w + xx.clamp(0, w - 1)
        return torch.where(ok, flat[idx], torch.zeros((), dtype=maps.dtype))

    v00, v01, v10, v11 = tap(y0, x0), tap(y0, x0 + 1), tap(y0 + 1, x0), tap(y0 + 1, x0 + 1)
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
    out_p, out_c = [], []
    for lo in range(0, len(p0), config.chunk):
        sl = slice(lo, lo + config.chunk)
        qq, ii = q_t[sl], idx_t[sl]
        fr = free_t[sl] if free_t is not None else None

        def fun(params, jac=True, qq=qq, ii=ii, fr=fr):
            uv, depth, J, _ = model.project(params, ii, jac=jac)
            r = ((uv - qq) / W).reshape(len(params), 4)
            rr, Jg = model.reg(params, a1, a2, jac=jac)
            valid = (depth > 1e-3).all(-1)
            if not jac:
                return torch.cat([r, rr], 1), None, valid
            Jr = (J / W).reshape(len(params), 4, model.P)
            Jall = torch.cat([Jr, Jg], 1)
            # a free parameter's multiplier is 1 (exact): only locked problems need it
            return torch.cat([r, rr], 1), (Jall * fr[:, None, :] if fr is not None else Jall), valid

        with _threads(config.threads):
            p_opt, cost, valid = _lm(fun, p0[sl], config.init_iters)
        out_p.append(p_opt)
        out_c.append(torch.where(valid, cost, torch.full_like(cost, math.inf)))
    if not out_p:
        return np.zeros((0, model.P)), np.zeros(0)
    return torch.cat(out_p).numpy(), torch.cat(out_c).numpy()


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

