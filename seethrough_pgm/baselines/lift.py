"""From a 2D detection (box + viewpoint + model) to a 3D object on the floor.

Both baselines detect in the image: a box, an azimuth *relative to the viewing ray*
(the observation angle ``alpha``) and, for the exemplar method, a model. The world azimuth is
``theta = alpha + phi`` where ``phi`` is the floor azimuth of the ray through the box centre
(same parametrisation as object azimuths: a ray of azimuth ``phi`` points along
``front_direction(phi)``), so ``alpha = 0`` is an object whose front points away from the
camera. With the pose held, the floor position ``(x, z)`` (and, optionally, the scale ``s``) is
the least-squares fit of the projected model's 2D box to the detected box (scipy
``least_squares``; the paper used Ceres), both boxes clipped to the image.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import ConvexHull, QhullError

from seethrough_pgm.world.boxes import box_iou2d
from seethrough_pgm.world.geometry import object_to_world, wrap_angle
from seethrough_pgm.world.mockup import MockupObject, SceneMockup
from seethrough_pgm.world.schema import Pose

__all__ = [
    "BoxFit",
    "MAX_LIFT_DISTANCE_M",
    "ray_azimuth",
    "observation_angle",
    "world_azimuth",
    "lift_detections",
    "hull_points",
    "projected_box",
    "fit_box",
    "box_iou2d",
    "nms",
]


#: Farthest floor distance (m) of a lifted detection: indoor objects farther than this are
#: fits that ran off along a ray close to the horizon.
MAX_LIFT_DISTANCE_M = 100.0


def ray_azimuth(camera, uv: np.ndarray) -> np.ndarray:
    """Floor azimuth ``phi`` of the rays through pixels ``uv [..., 2]``.

    ``front_direction(phi)`` is the ray's horizontal direction: ``phi = atan2(-dx, -dz)``.
    """
    d = camera.rays(np.asarray(uv, float))
    return np.arctan2(-d[..., 0], -d[..., 2])


def observation_angle(camera, uv: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``alpha = wrap(theta - phi(uv))`` in ``[-pi, pi)`` (what the image shows of the object)."""
    return wrap_angle(np.asarray(theta, float) - ray_azimuth(camera, uv))


def world_azimuth(camera, uv: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Inverse of :func:`observation_angle`: ``theta = wrap(alpha + phi(uv))``."""
    return wrap_angle(np.asarray(alpha, float) + ray_azimuth(camera, uv))


def hull_points(vertices: np.ndarray) -> np.ndarray:
    """The convex-hull vertices of a mesh (the 2D box of a projection only needs these)."""
    v = np.asarray(vertices, float)
    try:
        return v[ConvexHull(v).vertices]
    except (QhullError, ValueError):
        return v


def projected_box(camera, points: np.ndarray, x: float, z: float, theta: float,
                  s: float = 1.0) -> np.ndarray:
    """2D box ``(x0, y0, x1, y1)`` of object-frame ``points`` placed at the pose (NaN if behind)."""
    uv = camera.project(object_to_world(points, x, z, theta, s))
    if not np.all(np.isfinite(uv)):
        return np.full(4, np.nan)
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def _clip_box(b: np.ndarray, W: int, H: int) -> np.ndarray:
    lo = np.array([-0.5, -0.5, -0.5, -0.5])
    hi = np.array([W - 0.5, H - 0.5, W - 0.5, H - 0.5])
    return np.clip(b, lo, hi)


@dataclass(frozen=True)
class BoxFit:
    """Result of :func:`fit_box`: pose ``(x, z, theta, s)``, final box residual (pixels, RMS
    over the four sides) and whether the fit converged to a pose in front of the camera."""

    x: float
    z: float
    theta: float
    s: float
    rms_px: float
    ok: bool


def fit_box(camera, points: np.ndarray, theta: float, box: Sequence[float], *,
            fit_scale: bool = False, scale_sigma: float = 0.1, depth_offset: float = 0.25,
            max_nfev: int = 60) -> BoxFit:
    """Floor position (and optionally scale) whose projected ``points`` box matches ``box``.

    Parameters
    ----------
    camera : Camera
    points : array [P, 3]
        Object-frame points of the model (its hull vertices, see :func:`hull_points`).
    theta : float
        World azimuth, held fixed.
    box : (x0, y0, x1, y1)
        Detected box in pixels.
    fit_scale : bool
        Also fit ``log s`` with a Gaussian prior of ``scale_sigma`` around 0 (s = 1).
    depth_offset : float
        Initial guess: the floor point under the box's bottom centre, pushed this far (metres)
        along the viewing ray (the object's centre lies behind its nearest floor contact).

    Returns
    -------
    BoxFit
        ``ok`` is False where the box's bottom lies above the horizon or the fit puts the
        object behind the camera.
    """
    b = np.asarray(box, float).reshape(4)
    if not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
        raise ValueError(f"box must be finite (x0, y0, x1, y1) with x1 > x0, y1 > y0, got {b.tolist()}")
    W, H = camera.width, camera.height
    target = _clip_box(b, W, H)
    scale_px = max(8.0, b[3] - b[1])
    g = camera.ground_points(np.array([0.5 * (b[0] + b[2]), b[3]]))
    if not np.all(np.isfinite(g)):
        return BoxFit(np.nan, np.nan, float(theta), 1.0, np.inf, False)
    ray = g - camera.center
    ray = ray[[0, 2]] / max(1e-9, np.linalg.norm(ray[[0, 2]]))
    x0 = np.array([g[0] + depth_offset * ray[0], g[2] + depth_offset * ray[1]])
    pts = np.asarray(points, float)
    big = 10.0 * max(W, H)

    def residual(q):
        s = float(np.exp(q[2])) if fit_scale else 1.0
        pb = projected_box(camera, pts, q[0], q[1], theta, s)
        r = np.full(4, big / scale_px) if not np.all(np.isfinite(pb)) else \
            (_clip_box(pb, W, H) - target) / scale_px
        if fit_scale:
            r = np.append(r, q[2] / scale_sigma * 0.05)
        return r

    q0 = np.append(x0, 0.0) if fit_scale else x0
    res = least_squares(residual, q0, method="trf", x_scale=np.append([0.2, 0.2], [0.05])[: len(q0)],
                        diff_step=1e-3, max_nfev=max_nfev)
    q = res.x
    s = float(np.exp(q[2])) if fit_scale else 1.0
    pb = projected_box(camera, pts, q[0], q[1], theta, s)
    ok = bool(np.all(np.isfinite(pb)))
    rms = float(np.sqrt(np.mean((_clip_box(pb, W, H) - target) ** 2))) if ok else np.inf
    return BoxFit(float(q[0]), float(q[1]), float(theta), s, rms, ok)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float = 0.4, max_out: int | None = None) -> np.ndarray:
    """Greedy non-maximum suppression; indices kept, best score first."""
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    order = np.argsort(-np.asarray(scores, float), kind="stable")
    if len(order) == 0:
        return order
    J = box_iou2d(boxes, boxes)
    keep = []
    alive = np.ones(len(boxes), bool)
    for i in order:
        if not alive[i]:
            continue
        keep.append(i)
        if max_out is not None and len(keep) >= max_out:
            break
        alive &= J[i] <= iou
    return np.array(keep, int)


def lift_detections(dets, camera, object_class, *, method: str, fit_scale: bool,
                    scale_sigma: float = 0.1, timings: dict | None = None, info: dict | None = None,
                    max_rms_frac: float = 0.5, max_distance_m: float = MAX_LIFT_DISTANCE_M):
    """Detections ``(box, score, theta, ObjectModel, hull points)`` -> ``SceneMockup``.

    A detection whose fit fails (box above the horizon, object behind the camera), leaves a
    residual above ``max_rms_frac`` of its box height, or lands farther than
    ``max_distance_m`` from the camera on the floor (a box whose bottom edge is close under
    the horizon) is dropped (counted in ``inference["dropped"]``).
    """
    t = time.perf_counter()
    objs, dropped = [], 0
    names = object_class.keypoint_names
    for box, score, theta, m, hull in dets:
        f = fit_box(camera, hull, theta, box, fit_scale=fit_scale, scale_sigma=scale_sigma)
        far = np.hypot(f.x - camera.center[0], f.z - camera.center[2]) > max_distance_m
        if not f.ok or f.rms_px > max_rms_frac * max(1.0, box[3] - box[1]) or far:
            dropped += 1
            continue
        w, h, d = m.dims
        kp = object_to_world(m.keypoints_of(names), f.x, f.z, f.theta, f.s) \
            if set(names) <= set(m.keypoint_names) else None
        objs.append(MockupObject(
            cls=object_class.name, pose=Pose(f.x, f.z, f.theta, f.s), dims=(w, h, d),
            model_id=m.model_id, score=float(np.clip(score, 0.0, 1.0)),
            box=np.array([f.x, f.z, f.s * w / 2, f.s * d / 2, f.theta, 0.0, f.s * h]),
            iteration=1, keypoints_3d=kp))
    tm = dict(timings or {})
    tm["lift"] = time.perf_counter() - t
    inf = {"method": method, "detections": len(dets), "dropped": dropped,
           "candidates": {object_class.name: len(dets)},
           "timings": {k: round(v, 4) for k, v in tm.items()}, **(info or {})}
    return SceneMockup(tuple(objs), camera=camera, inference=inf)
