"""Ground-aligned 3D boxes rotated about the vertical, their intersections and IoU3D.

A box is a row of 7 numbers ``(cx, cz, hx, hz, yaw, y_min, y_max)``: floor centre, half extents
along the object's own x and z axes, azimuth ``yaw`` about +y (the world convention of
``docs/schema.md``: object-to-world ``R_y(yaw)``, ``R_y(t) = [[c,0,s],[0,1,0],[-s,0,c]]``), and the
vertical extent. Everything is vectorised over boxes and pairs of boxes.

Examples
--------
>>> import numpy as np
>>> a = np.array([0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 1.0])
>>> b = np.array([0.5, 0.0, 0.5, 0.5, 0.0, 0.0, 1.0])
>>> round(float(iou3d(a[None], b[None])[0, 0]), 4)
0.3333
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BOX_FIELDS",
    "box_corners_3d",
    "box_corners_xz",
    "box_from_points",
    "box_iou2d",
    "box_volume",
    "floor_intersection_area",
    "intersection_volume",
    "iou3d",
    "overlap_fraction",
    "project_boxes",
]

BOX_FIELDS = ("cx", "cz", "hx", "hz", "yaw", "y_min", "y_max")


def _check(boxes: np.ndarray, name: str) -> np.ndarray:
    b = np.asarray(boxes, dtype=float)
    if b.ndim == 1:
        b = b[None]
    if b.ndim != 2 or b.shape[1] != 7:
        raise ValueError(f"{name} must have shape [N, 7] {BOX_FIELDS}, got {np.shape(boxes)}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"{name} contains non-finite values")
    if np.any(b[:, 2:4] < 0) or np.any(b[:, 6] < b[:, 5]):
        raise ValueError(f"{name} has negative extents")
    return b


def box_corners_xz(boxes: np.ndarray) -> np.ndarray:
    """Floor footprint corners ``[N, 4, 2]`` (x, z), counter-clockwise in the (x, z) plane."""
    b = _check(boxes, "boxes")
    c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)  # (x, z) signs
    lx = local[None, :, 0] * b[:, 2:3]
    lz = local[None, :, 1] * b[:, 3:4]
    # R_y(t) maps (x, z) -> (c x + s z, -s x + c z)
    wx = c[:, None] * lx + s[:, None] * lz + b[:, 0:1]
    wz = -s[:, None] * lx + c[:, None] * lz + b[:, 1:2]
    pts = np.stack([wx, wz], -1)
    # orient counter-clockwise in (x, z) coordinates (positive shoelace area)
    area = _shoelace(pts)
    pts[area < 0] = pts[area < 0][:, ::-1]
    return pts


def _shoelace(p: np.ndarray) -> np.ndarray:
    x, y = p[..., 0], p[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y, -1)


def box_volume(boxes: np.ndarray) -> np.ndarray:
    """Volumes ``[N]``."""
    b = _check(boxes, "boxes")
    return 4.0 * b[:, 2] * b[:, 3] * (b[:, 6] - b[:, 5])


def box_from_points(points: np.ndarray, yaw: np.ndarray, floor: bool = True) -> np.ndarray:
    """Tightest yaw-aligned box around 3D points.

    Parameters
    ----------
    points : array [N, P, 3]
        World points (x, y, z) of each object (keypoints or mesh vertices); NaN rows ignored.
    yaw : array [N]
        Azimuth of each object.
    floor : bool
        Extend the box down to the floor (y = 0).

    Returns
    -------
    array [N, 7]
    """
    p = np.asarray(points, float)
    if p.ndim == 2:
        p = p[None]
    yaw = np.broadcast_to(np.asarray(yaw, float), (p.shape[0],))
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    # world -> object frame (x, z): inverse rotation R_y(-yaw)
    lx = c * p[..., 0] - s * p[..., 2]
    lz = s * p[..., 0] + c * p[..., 2]
    xmin, xmax = np.nanmin(lx, 1), np.nanmax(lx, 1)
    zmin, zmax = np.nanmin(lz, 1), np.nanmax(lz, 1)
    ymin, ymax = np.nanmin(p[..., 1], 1), np.nanmax(p[..., 1], 1)
    if floor:
        ymin = np.minimum(ymin, 0.0)
    mx, mz = 0.5 * (xmin + xmax), 0.5 * (zmin + zmax)
    c, s = c[:, 0], s[:, 0]
    cx = c * mx + s * mz
    cz = -s * mx + c * mz
    return np.stack([cx, cz, 0.5 * (xmax - xmin), 0.5 * (zmax - zmin), yaw, ymin, ymax], 1)


def _inside(pts: np.ndarray, poly: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """pts [P, M, 2] inside convex CCW poly [P, 4, 2] -> [P, M]."""
    a = poly[:, None, :, :]  # P,1,4,2
    e = np.roll(poly, -1, 1)[:, None] - a
    d = pts[:, :, None, :] - a
    cross = e[..., 0] * d[..., 1] - e[..., 1] * d[..., 0]
    return np.all(cross >= -tol, -1)


def floor_intersection_area(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Area of the intersection of the floor footprints of paired boxes ``a[i]``, ``b[i]`` -> [P]."""
    pa, pb = box_corners_xz(a), box_corners_xz(b)
    n = pa.shape[0]
    if n == 0:
        return np.zeros(0)
    # candidate vertices: corners inside the other box, and edge-edge crossings
    ina = _inside(pa, pb)
    inb = _inside(pb, pa)
    p1, p2 = pa, np.roll(pa, -1, 1)
    q1, q2 = pb, np.roll(pb, -1, 1)
    r = (p2 - p1)[:, :, None, :]  # P,4,1,2
    s = (q2 - q1)[:, None, :, :]  # P,1,4,2
    qp = q1[:, None, :, :] - p1[:, :, None, :]
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / denom
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / denom
    ok = (np.abs(denom) > 1e-15) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    cross_pts = (p1[:, :, None, :] + np.where(ok, t, 0.0)[..., None] * r).reshape(n, 16, 2)
    pts = np.concatenate([pa, pb, cross_pts], 1)  # P,24,2
    mask = np.concatenate([ina, inb, ok.reshape(n, 16)], 1)
    cnt = mask.sum(1)
    w = mask.astype(float)
    centre = (pts * w[..., None]).sum(1) / np.maximum(cnt, 1)[:, None]
    ang = np.arctan2(pts[..., 1] - centre[:, None, 1], pts[..., 0] - centre[:, None, 0])
    ang = np.where(mask, ang, np.inf)
    order = np.argsort(ang, 1)
    sp = np.take_along_axis(pts, order[..., None], 1)
    smask = np.take_along_axis(mask, order, 1)
    first = sp[:, :1, :]
    sp = np.where(smask[..., None], sp, first)
    area = np.abs(_shoelace(sp))
    return np.where(cnt >= 3, area, 0.0)


def _pairs(a: np.ndarray, b: np.ndarray):
    a, b = _check(a, "a"), _check(b, "b")
    ia, ib = np.meshgrid(np.arange(len(a)), np.arange(len(b)), indexing="ij")
    return a, b, ia.ravel(), ib.ravel()


def intersection_volume(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection volumes of every box in ``a`` [N] with every box in ``b`` [M] -> [N, M]."""
    a, b, ia, ib = _pairs(a, b)
    out = np.zeros((len(a), len(b)))
    if out.size == 0:
        return out
    dy = np.minimum(a[ia, 6], b[ib, 6]) - np.maximum(a[ia, 5], b[ib, 5])
    # cheap reject on circumscribed circles before the polygon work
    rad = np.hypot(a[ia, 2], a[ia, 3]) + np.hypot(b[ib, 2], b[ib, 3])
    near = (np.hypot(a[ia, 0] - b[ib, 0], a[ia, 1] - b[ib, 1]) < rad) & (dy > 0)
    if np.any(near):
        area = floor_intersection_area(a[ia[near]], b[ib[near]])
        vals = np.zeros(len(ia))
        vals[near] = area * dy[near]
        out = vals.reshape(len(a), len(b))
    return out


def iou3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in ``a`` with every box in ``b`` -> [N, M] (the paper's J_3)."""
    inter = intersection_volume(a, b)
    union = box_volume(a)[:, None] + box_volume(b)[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def overlap_fraction(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection volume over the smaller of the two volumes -> [N, M] (0 for empty boxes)."""
    inter = intersection_volume(a, b)
    small = np.minimum(box_volume(a)[:, None], box_volume(b)[None, :])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(small > 0, inter / small, 0.0)


def box_corners_3d(boxes: np.ndarray) -> np.ndarray:
    """World corners ``[N, 8, 3]`` of ground-aligned boxes (bottom face first)."""
    b = np.asarray(boxes, float).reshape(-1, 7)
    xz = box_corners_xz(b)
    bottom = np.stack([xz[..., 0], np.repeat(b[:, 5:6], 4, 1), xz[..., 1]], -1)
    top = bottom.copy()
    top[..., 1] = b[:, 6:7]
    return np.concatenate([bottom, top], 1)


def project_boxes(boxes: np.ndarray, camera) -> tuple[np.ndarray, np.ndarray]:
    """Image rectangles of ground-aligned 3D boxes [n, 7]: the bounding rectangle of each
    box's projected corners (corners behind the camera left out), clipped to the image.
    Returns ``(rects [n, 4], kept [n] bool)``; a box with no area inside the image is not
    kept (its row is NaN)."""
    boxes = np.asarray(boxes, float).reshape(-1, 7)
    rects = np.full((len(boxes), 4), np.nan)
    if not len(boxes):
        return rects, np.zeros(0, bool)
    uv = camera.project(box_corners_3d(boxes))  # [n, 8, 2], NaN behind the camera
    ok = np.isfinite(uv).all(-1)  # [n, 8]
    lo = np.where(ok[..., None], uv, np.inf).min(1)
    hi = np.where(ok[..., None], uv, -np.inf).max(1)
    size = np.array([camera.width, camera.height], float)
    lo, hi = np.clip(lo, 0, size), np.clip(hi, 0, size)
    kept = ok.any(1) & (hi > lo).all(1)
    rects[kept] = np.concatenate([lo, hi], 1)[kept]
    return rects, kept


def box_iou2d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of image boxes ``a [N, 4]`` and ``b [M, 4]`` (x0, y0, x1, y1) -> ``[N, M]``; a pair
    whose union has no area has IoU 0.

    >>> box_iou2d(np.array([[0, 0, 2, 2.]]), np.array([[1, 0, 3, 2.]])).round(4).tolist()
    [[0.3333]]
    """
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    ix = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = ix * iy
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)
