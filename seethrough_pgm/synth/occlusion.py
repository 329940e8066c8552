"""The paper's occlusion measure and the low / medium / heavy bins, defined once.

Paper (Results, "Performance under increasing occlusion"): "we compute how many chairs lie
along view rays connecting the estimated camera location with points on a discrete grid on the
image plane. We used the objects' bounding boxes for this visibility computation."

Our reading, per object: lay a ``grid x grid`` lattice over the object's projected 3D box (its
amodal 2D box); keep the lattice rays that hit the object's own 3D box; for each, count the
*other* objects (of any class) whose 3D boxes the ray enters before it enters the object's box;
the measure is the mean count over those rays (0 = nothing in front, 1 = on average one object
in front). Objects entirely outside the view get NaN.

A predicted object is binned as its matched ground-truth object or, unmatched, by its own
measure against the ground-truth scene: :func:`occlusion_of_boxes` with ``targets`` the predicted
boxes and ``scene_boxes`` the ground truth.
"""

from __future__ import annotations

import numpy as np

from seethrough_pgm.world.camera import Camera

__all__ = [
    "BINS",
    "BIN_EDGES",
    "GRID",
    "occlusion_bin",
    "occlusion_bins",
    "occlusion_measures",
    "occlusion_of_boxes",
    "prediction_bins",
    "box_corners",
]

#: Bin names, from least to most occluded.
BINS: tuple[str, ...] = ("low", "medium", "heavy")
#: Edges: low = [0, 0.25), medium = [0.25, 1), heavy = [1, inf) objects in front on average
#: (heavy: at least one object in front along the average ray). On a 300-image test split the
#: chairs' mean visible pixel fractions were 0.99 / 0.79 / 0.58 in these bins.
BIN_EDGES: tuple[float, float] = (0.25, 1.0)
#: Lattice size over each object's box.
GRID = 8


def occlusion_bin(measure: float) -> str:
    """The bin of one measure (``low`` / ``medium`` / ``heavy``).

    Raises
    ------
    ValueError
        For a NaN or negative measure (an object out of view has no bin).
    """
    if not np.isfinite(measure) or measure < 0:
        raise ValueError(f"occlusion measure must be finite and >= 0, got {measure}")
    return BINS[int(np.searchsorted(BIN_EDGES, measure, side="right"))]


def occlusion_bins(measures: np.ndarray) -> list[str | None]:
    """Bins of many measures (``None`` where the measure is NaN)."""
    return [None if not np.isfinite(m) else occlusion_bin(float(m)) for m in np.asarray(measures)]


def box_corners(objects) -> np.ndarray:
    """World corners ``[N, 8, 3]`` of scene objects' 3D boxes (``SceneObject.box3d``)."""
    return np.array([o.box3d() for o in objects]).reshape(-1, 8, 3)


def _box_frames(corners: np.ndarray):
    """Centre, axes (unit rows) and half extents of oriented boxes from their 8 corners.

    Corner order of ``SceneObject.box3d``: index = 4*y + 2*z + x bits.
    """
    c = corners.mean(1)
    ex = corners[:, 1] - corners[:, 0]
    ey = corners[:, 4] - corners[:, 0]
    ez = corners[:, 2] - corners[:, 0]
    axes = np.stack([ex, ey, ez], 1)
    half = np.linalg.norm(axes, axis=-1) / 2
    axes = axes / np.maximum(2 * half[..., None], 1e-12)
    return c, axes, half


def _ray_box(origin: np.ndarray, dirs: np.ndarray, c, axes, half):
    """Slab test of rays ``[R, 3]`` from one origin against boxes: entry t ``[R, N]`` (inf: miss)."""
    o_loc = np.einsum("nij,nj->ni", axes, origin[None, :] - c)  # [N, 3]
    d_loc = np.einsum("nij,rj->rni", axes, dirs)  # [R, N, 3]
    return _slab(o_loc[None], d_loc, half[None])


def _slab(o_loc, d_loc, half):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d_loc
        t1 = (-half - o_loc) * inv
        t2 = (half - o_loc) * inv
    tmin = np.nanmax(np.minimum(t1, t2), -1)
    tmax = np.nanmin(np.maximum(t1, t2), -1)
    hit = (tmax >= np.maximum(tmin, 0)) & np.isfinite(tmin)
    return np.where(hit, np.maximum(tmin, 0), np.inf)


def occlusion_of_boxes(camera: Camera, targets: np.ndarray, scene_boxes: np.ndarray,
                       exclude: np.ndarray | None = None, grid: int = GRID) -> np.ndarray:
    """Occlusion measure of each target box against the boxes of a scene.

    Parameters
    ----------
    camera : Camera
    targets : array [T, 8, 3]
        Corners of the boxes to measure.
    scene_boxes : array [N, 8, 3]
        Corners of the scene's boxes (possible occluders).
    exclude : int array [T], optional
        Index into ``scene_boxes`` of each target itself (-1: none), not counted as an occluder.
    grid : int
        Lattice size.

    Returns
    -------
    array [T]
        Mean number of scene boxes in front along the lattice rays; NaN when out of view.
    """
    targets = np.asarray(targets, float).reshape(-1, 8, 3)
    scene_boxes = np.asarray(scene_boxes, float).reshape(-1, 8, 3)
    T = len(targets)
    exclude = np.full(T, -1) if exclude is None else np.asarray(exclude, int)
    out = np.full(T, np.nan)
    if T == 0:
        return out
    C = camera.center
    Xc = camera.to_camera(targets)  # [T, 8, 3]
    uv = camera.project(targets)
    front = Xc[..., 2] > 1e-9
    # Lattice over the in-front corners' image box, clipped to the image.
    big = 1e9
    lo = np.where(front[..., None], uv, big).min(1)
    hi = np.where(front[..., None], uv, -big).max(1)
    lo = np.maximum(lo, -0.5)
    hi = np.minimum(hi, [camera.width - 0.5, camera.height - 0.5])
    valid = (front.sum(1) >= 2) & np.all(hi > lo, 1)
    if not valid.any():
        return out
    vi = np.nonzero(valid)[0]
    g = (np.arange(grid) + 0.5) / grid
    gu = lo[vi, 0, None] + g[None] * (hi[vi, 0] - lo[vi, 0])[:, None]  # [V, G]
    gv = lo[vi, 1, None] + g[None] * (hi[vi, 1] - lo[vi, 1])[:, None]
    px = np.stack([np.repeat(gu, grid, 1), np.tile(gv, (1, grid))], -1)  # [V, G*G, 2]
    dirs = camera.rays(px.reshape(-1, 2))  # [V*G*G, 3]
    owner = np.repeat(vi, grid * grid)
    tc, ta, th = _box_frames(targets)
    o_loc = np.einsum("rij,rj->ri", ta[owner], C[None] - tc[owner])
    d_loc = np.einsum("rij,rj->ri", ta[owner], dirs)
    t_self = _slab(o_loc, d_loc, th[owner])  # [R]
    if len(scene_boxes):
        t = _ray_box(C, dirs, *_box_frames(scene_boxes))  # [R, N]
        in_front = t < t_self[:, None]
        ex = exclude[owner]
        has = ex >= 0
        in_front[np.nonzero(has)[0], ex[has]] = False
        count = in_front.sum(1).astype(float)
    else:
        count = np.zeros(len(owner))
    hit = np.isfinite(t_self)
    num = np.bincount(owner[hit], weights=count[hit], minlength=T)
    den = np.bincount(owner[hit], minlength=T)
    ok = den > 0
    out[ok] = num[ok] / den[ok]
    return out


def occlusion_measures(scene, camera: Camera, grid: int = GRID) -> np.ndarray:
    """The measure ``[N]`` of every object of a scene against the others."""
    B = box_corners(scene.objects)
    return occlusion_of_boxes(camera, B, B, exclude=np.arange(len(B)), grid=grid)


def prediction_bins(predicted, truth_scene, camera: Camera, match=None,
                    truth_bins=None) -> list[str | None]:
    """Occlusion bins of predicted objects, as the evaluation bins them.

    Parameters
    ----------
    predicted : sequence of SceneObject
        Predicted objects (anything with ``box3d()``).
    truth_scene : Scene
        The ground truth.
    camera : Camera
    match : sequence of int, optional
        Per prediction, the index of its matched ground-truth object or -1 (default: none matched).
    truth_bins : sequence of str, optional
        Bins of the ground-truth objects (default: computed with :func:`occlusion_measures`).

    Returns
    -------
    list
        A matched prediction takes its match's bin; an unmatched one the bin of its own measure
        against the ground-truth boxes (None when it is out of view).
    """
    predicted = list(predicted)
    match = [-1] * len(predicted) if match is None else [int(m) for m in match]
    if len(match) != len(predicted):
        raise ValueError(f"match: need {len(predicted)} entries, got {len(match)}")
    if truth_bins is None:
        truth_bins = occlusion_bins(occlusion_measures(truth_scene, camera))
    own = occlusion_of_boxes(camera, box_corners(predicted), box_corners(truth_scene.objects))
    out: list[str | None] = []
    for i, m in enumerate(match):
        if m >= 0:
            if m >= len(truth_bins):
                raise ValueError(f"match[{i}]: {m} is not a ground-truth object")
            out.append(truth_bins[m])
        else:
            out.append(None if not np.isfinite(own[i]) else occlusion_bin(float(own[i])))
    return out
