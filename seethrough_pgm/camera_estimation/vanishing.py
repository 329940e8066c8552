"""Manhattan vanishing points: geometry, RANSAC hypotheses, scoring and the EM refinement.

Part of :mod:`seethrough_pgm.camera_estimation` (which re-exports its names).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from seethrough_pgm.camera_estimation.result import LENGTH_POWER, OUTLIER


# ----------------------------------------------------------------------------- geometry
def _homog_lines(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    ones = np.ones(p.shape[:-1] + (1,))
    ln = np.cross(np.concatenate([p, ones], -1), np.concatenate([q, ones], -1))
    return ln / np.linalg.norm(ln[..., :2], axis=-1, keepdims=True)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def _residuals(V: np.ndarray, m: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Signed sine of the angle between segment directions and the lines to VPs.

    ``V [..., 3]`` homogeneous VPs (normalised coordinates), ``m, e [N, 2]`` midpoints and
    unit directions; result ``[..., N]``.
    """
    w = V[..., None, :2] - V[..., None, 2:3] * m  # direction midpoint -> VP (homogeneous)
    cross = e[:, 0] * w[..., 1] - e[:, 1] * w[..., 0]
    nrm = np.linalg.norm(w, axis=-1)
    return cross / np.maximum(nrm, 1e-12)


def _vps(M: np.ndarray, F: np.ndarray | float) -> np.ndarray:
    """VPs ``[..., 3(k), 3]`` of frame columns ``M [..., 3, 3]`` for focal ``F`` (normalised)."""
    F = np.asarray(F, float)[..., None, None]
    D = np.swapaxes(M, -1, -2)  # rows = directions
    return np.concatenate([D[..., :2] * F, D[..., 2:]], -1)


def _pitch_roll(up: np.ndarray) -> tuple[float, float]:
    """Pitch and roll (degrees) from world up in camera coordinates (Camera.look's senses)."""
    # For Camera.look, R @ e_y = (-sin r cos p, -cos r cos p, -sin p).
    pitch = math.degrees(math.asin(float(np.clip(-up[2], -1.0, 1.0))))
    roll = math.degrees(math.atan2(-up[0], -up[1]))
    return pitch, roll


def _up_index(M: np.ndarray) -> int:
    return int(np.argmax(np.abs(M[1])))


def _up_vector(M: np.ndarray) -> np.ndarray:
    k = _up_index(M)
    u = M[:, k]
    return -u if u[1] > 0 else u


# ----------------------------------------------------------------------------- estimation
@dataclass(frozen=True)
class _Segs:
    m: np.ndarray  # midpoints, normalised coordinates
    e: np.ndarray  # unit directions
    length: np.ndarray  # pixels
    tau: np.ndarray  # inlier threshold (sine)
    sigma: np.ndarray  # residual noise (sine)
    lines: np.ndarray  # homogeneous lines, normalised coordinates
    weight: np.ndarray  # score weight (length ** LENGTH_POWER)


def _prepare(segs_px: np.ndarray, cx: float, cy: float, S: float, aspect: float,
             sigma0: float, sigma_px: float, tau_max: float) -> _Segs:
    p = np.stack([(segs_px[:, 0] - cx) / S, (segs_px[:, 1] - cy) / S * aspect], -1)
    q = np.stack([(segs_px[:, 2] - cx) / S, (segs_px[:, 3] - cy) / S * aspect], -1)
    d = q - p
    length = np.hypot(segs_px[:, 2] - segs_px[:, 0], segs_px[:, 3] - segs_px[:, 1])
    sigma = np.sqrt(sigma0**2 + (2.0 * sigma_px / length) ** 2)
    tau = np.minimum(3.0 * sigma, tau_max)
    return _Segs(m=0.5 * (p + q), e=_unit(d), length=length, tau=tau, sigma=sigma,
                 lines=_homog_lines(p, q), weight=length**LENGTH_POWER)


def _hypotheses(sg: _Segs, rng: np.random.Generator, n4: int, n3: int,
                F_grid: np.ndarray, F_range: tuple[float, float],
                F_fixed: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Manhattan frames ``M [H, 3, 3]`` (columns = directions) and focals ``F [H]``."""
    N = len(sg.length)
    p = sg.weight / sg.weight.sum()
    Ms, Fs = [], []
    L = sg.lines
    if F_fixed is None and n4 > 0:
        idx = rng.choice(N, size=(n4, 4), p=p)
        v1 = np.cross(L[idx[:, 0]], L[idx[:, 1]])
        v2 = np.cross(L[idx[:, 2]], L[idx[:, 3]])
        with np.errstate(invalid="ignore", divide="ignore"):
            F2 = -(v1[:, 0] * v2[:, 0] + v1[:, 1] * v2[:, 1]) / (v1[:, 2] * v2[:, 2])
        ok = np.isfinite(F2) & (F2 > F_range[0] ** 2) & (F2 < F_range[1] ** 2)
        ok &= (idx[:, 0] != idx[:, 1]) & (idx[:, 2] != idx[:, 3])
        F = np.sqrt(np.where(ok, F2, 1.0))[ok]
        v1, v2 = v1[ok], v2[ok]
        d1 = _unit(np.concatenate([v1[:, :2] / F[:, None], v1[:, 2:]], -1))
        d2 = np.concatenate([v2[:, :2] / F[:, None], v2[:, 2:]], -1)
        d2 = _unit(d2 - (d2 * d1).sum(-1, keepdims=True) * d1)
        d3 = np.cross(d1, d2)
        Ms.append(np.stack([d1, d2, d3], -1))
        Fs.append(F)
    grid = np.array([F_fixed]) if F_fixed is not None else F_grid
    n_per = max(1, (n3 + (n4 if F_fixed is not None else 0)) // len(grid))
    for F in grid:
        idx = rng.choice(N, size=(n_per, 3), p=p)
        ok = (idx[:, 0] != idx[:, 1]) & (idx[:, 2] != idx[:, 0]) & (idx[:, 2] != idx[:, 1])
        idx = idx[ok]
        Kt = np.array([F, F, 1.0])
        v1 = np.cross(L[idx[:, 0]], L[idx[:, 1]])
        d1 = _unit(np.concatenate([v1[:, :2] / F, v1[:, 2:]], -1))
        n3v = _unit(L[idx[:, 2]] * Kt)  # interpretation-plane normal K^T l
        d2 = _unit(np.cross(d1, n3v))
        d3 = np.cross(d1, d2)
        M = np.stack([d1, d2, d3], -1)
        good = np.all(np.isfinite(M), axis=(1, 2))
        Ms.append(M[good])
        Fs.append(np.full(int(good.sum()), F))
    return np.concatenate(Ms), np.concatenate(Fs)


def _score(M: np.ndarray, F: np.ndarray, sg: _Segs, chunk: int = 256) -> np.ndarray:
    out = np.empty(len(M))
    for s in range(0, len(M), chunk):
        V = _vps(M[s : s + chunk], F[s : s + chunk])
        r = np.abs(_residuals(V, sg.m, sg.e))  # [h, 3, N]
        g = np.clip(1.0 - (r / sg.tau) ** 2, 0.0, None).max(axis=1)
        out[s : s + chunk] = g @ sg.weight
    return out


def _prior_factor(Ms: np.ndarray, prior: tuple[float, float, float] | None) -> np.ndarray:
    """Gaussian orientation prior ``(pitch mean, pitch sd, roll sd)`` (degrees) per frame."""
    if prior is None:
        return np.ones(len(Ms))
    mu, sd_p, sd_r = prior
    k = np.argmax(np.abs(Ms[:, 1, :]), axis=1)
    up = Ms[np.arange(len(Ms)), :, k]
    up = up * -np.sign(up[:, 1:2] + 1e-300)
    pitch = np.degrees(np.arcsin(np.clip(-up[:, 2], -1, 1)))
    roll = np.degrees(np.arctan2(-up[:, 0], -up[:, 1]))
    return np.exp(-0.5 * (((pitch - mu) / sd_p) ** 2 + (roll / sd_r) ** 2))


def _distinct_modes(Ms: np.ndarray, Fs: np.ndarray, scores: np.ndarray, n: int) -> list[int]:
    """Indices of the ``n`` best hypotheses with pairwise different up vectors or focals."""
    order = np.argsort(-scores, kind="stable")[: 50 * n]
    k = np.argmax(np.abs(Ms[order, 1, :]), axis=1)
    up = Ms[order, :, k]  # [h, 3]
    up = up * -np.sign(up[:, 1:2] + 1e-300)
    logf = np.log(Fs[order])
    cos_tol = math.cos(math.radians(2.0))
    chosen: list[int] = []
    for j in range(len(order)):
        if all(up[j] @ up[c] < cos_tol or abs(logf[j] - logf[c]) > 0.05 for c in chosen):
            chosen.append(j)
            if len(chosen) == n:
                break
    return [int(order[c]) for c in chosen]


def _assign(M: np.ndarray, F: float, sg: _Segs) -> tuple[np.ndarray, np.ndarray]:
    r = np.abs(_residuals(_vps(M, F), sg.m, sg.e))  # [3, N]
    k = np.argmin(r, axis=0)
    rk = r[k, np.arange(r.shape[1])]
    return np.where(rk < sg.tau, k, OUTLIER), rk


def _params_to(x: np.ndarray, M0: np.ndarray) -> tuple[np.ndarray, float]:
    return Rotation.from_rotvec(x[:3]).as_matrix() @ M0, math.exp(x[3])


def _refine(M0: np.ndarray, F0: float, sg: _Segs, fix_focal: bool, F_prior: float,
            prior_sigma: float, n_iter: int) -> tuple[np.ndarray, float, np.ndarray, Any]:
    M, F = M0, F0
    res = None
    labels, _ = _assign(M, F, sg)
    for _ in range(n_iter):
        sel = labels >= 0
        if sel.sum() < 4:
            break
        k = labels[sel]
        m, e, sig = sg.m[sel], sg.e[sel], sg.sigma[sel]
        Mref = M

        def fun(x, Mref=Mref, k=k, m=m, e=e, sig=sig):
            Mx, Fx = _params_to(x, Mref)
            V = _vps(Mx, Fx)  # [3, 3]
            w = V[k, :2] - V[k, 2:3] * m
            r = (e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0]) / np.maximum(
                np.linalg.norm(w, axis=-1), 1e-12)
            r = r / sig
            if fix_focal:
                return r
            return np.append(r, (x[3] - math.log(F_prior)) / prior_sigma)

        x0 = np.array([0.0, 0.0, 0.0, math.log(F)])
        if fix_focal:
            res = least_squares(lambda x3, f=fun, lf=x0[3]: f(np.append(x3, lf)), x0[:3],
                                loss="soft_l1", f_scale=2.0, method="trf")
            xs = np.append(res.x, x0[3])
        else:
            res = least_squares(fun, x0, loss="soft_l1", f_scale=2.0, method="trf")
            xs = res.x
        M, F = _params_to(xs, Mref)
        new_labels, _ = _assign(M, F, sg)
        if np.array_equal(new_labels, labels):
            labels = new_labels
            break
        labels = new_labels
    return M, F, labels, res


def _posterior_std(res: Any, M: np.ndarray, F: float, fix_focal: bool) -> tuple[float, float, float]:
    """Standard deviations of pitch, roll (degrees) and log-focal from the last fit."""
    if res is None:
        return float("nan"), float("nan"), float("nan")
    J = np.asarray(res.jac)
    n, npar = J.shape
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return float("inf"), float("inf"), float("inf")
    dof = max(1, n - npar)
    cov *= max(1.0, 2.0 * res.cost / dof)

    def angles(x):
        Mx = Rotation.from_rotvec(x[:3]).as_matrix() @ M
        up = Mx[:, _up_index(M)]
        up = -up if up[1] > 0 else up
        return np.array(_pitch_roll(up))

    eps = 1e-6
    G = np.zeros((2, npar))
    base = angles(np.zeros(3))
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = eps
        G[:, j] = (angles(dx) - base) / eps
    s = np.sqrt(np.maximum(np.diag(G @ cov @ G.T), 0.0))
    s_logf = 0.0 if fix_focal else float(math.sqrt(max(cov[3, 3], 0.0)))
    return float(s[0]), float(s[1]), s_logf


def _horizon(up: np.ndarray, K: np.ndarray) -> np.ndarray:
    ln = np.linalg.inv(K).T @ up  # points x with up . K^-1 x = 0
    return ln / np.linalg.norm(ln[:2])


def _focal_from_fov(width: int, fov_deg: float) -> float:
    if not 0 < fov_deg < 180:
        raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
    return (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
