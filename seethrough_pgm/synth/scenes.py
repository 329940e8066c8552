"""Scene layouts: the arrangements people live in, with jitter, clutter and no interpenetration.

Families (:data:`FAMILIES`):

- ``dining``: a table with 2-10 chairs around it, some pushed in under the top;
- ``rows``: rows and grids of chairs (meeting rooms, lecture halls, waiting rooms; sometimes two
  rows facing each other, sometimes long tables in front of the rows);
- ``desks``: desks in a classroom grid or in face-to-face office pods, each with a chair;
- ``lounge``: sofa, coffee table and armchairs around it;
- ``stacks``: blocks of stacking chairs packed side by side and front to back as tightly as
  they go (the pose has no height, so vertical stacks are represented by these packed blocks);
- ``circle``: 5-12 chairs on a circle facing its centre (a seating circle), no table.

:data:`HELD_OUT_FAMILY` (``circle``) never appears in train, val or the prior's scene database
(:data:`TRAIN_FAMILIES`); it appears only in the test split, so results can be reported
in-family and held-out-family.

Every layout is built in a room-aligned frame, then turned by a multiple of 90 degrees (plus a
little jitter) and shifted; objects are kept apart by their coarse collision boxes
(:attr:`ObjectModel.collision`), so no two objects interpenetrate. Clutter (plants,
partitions, sofas, a stray chair) is added around the group.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from seethrough_pgm.objects.models import STYLES, ObjectModel, generate_model, model_from_id
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.schema import Pose, Room, Scene, SceneObject

__all__ = [
    "FAMILIES",
    "HELD_OUT_FAMILY",
    "LayoutError",
    "TRAIN_FAMILIES",
    "CLEARANCE",
    "SECOND_GROUP_P",
    "ModelPool",
    "generate_scene",
    "scene_database",
    "save_scene_database",
    "load_scene_database",
    "world_boxes",
    "boxes_collide",
    "interpenetrating_pairs",
    "sample_camera",
    "fit_room",
]

FAMILIES: tuple[str, ...] = ("dining", "rows", "desks", "lounge", "stacks", "circle")
#: The arrangement family left out of train, val and the prior's scene database.
HELD_OUT_FAMILY = "circle"
TRAIN_FAMILIES: tuple[str, ...] = tuple(f for f in FAMILIES if f != HELD_OUT_FAMILY)
#: Minimum gap (metres) kept between the collision boxes of two objects.
CLEARANCE = 0.005
#: Probability of a second group of the same family beside the first.
SECOND_GROUP_P = 0.25


# ---------------------------------------------------------------- model pool
class LayoutError(RuntimeError):
    """A layout family placed nothing for this seed (rare; a dataset writer draws the next seed)."""


class ModelPool:
    """A fixed set of models per (class, style) that layouts draw from, built lazily.

    Parameters
    ----------
    seed : int
        Pool seed (different splits use different pools, so test models are unseen).
    per_style : int
        Distinct models per (class, style).
    """

    def __init__(self, seed: int = 0, per_style: int = 16) -> None:
        if per_style < 1:
            raise ValueError(f"per_style must be >= 1, got {per_style}")
        self.seed = int(seed)
        self.per_style = int(per_style)
        self._cache: dict[tuple[str, str, int], ObjectModel] = {}

    def get(self, cls: str, style: str, i: int) -> ObjectModel:
        """Model ``i`` (modulo ``per_style``) of a (class, style)."""
        key = (cls, style, i % self.per_style)
        m = self._cache.get(key)
        if m is None:
            rng = np.random.default_rng([self.seed, STYLES[cls].index(style), key[2], 7919])
            m = generate_model(cls, rng, style)
            self._cache[key] = m
        return m

    def sample(self, cls: str, rng: np.random.Generator, style: str | Sequence[str] | None = None
               ) -> ObjectModel:
        """A model of ``cls``; ``style`` may be one style, a list to choose from, or None (any)."""
        if style is None:
            style = STYLES[cls]
        if not isinstance(style, str):
            style = style[int(rng.integers(len(style)))]
        return self.get(cls, style, int(rng.integers(self.per_style)))


# ---------------------------------------------------------------- collision geometry
_GEOM: dict[str, tuple[np.ndarray, np.ndarray, float, float]] = {}


def _geom(model: ObjectModel):
    """Per model, cached: local boxes [B, 7] at pose 0 / scale 1 and its bounding circle."""
    g = _GEOM.get(model.model_id)
    if g is None:
        b = model.collision
        loc = np.empty((len(b), 7))
        loc[:, 0] = (b[:, 0] + b[:, 3]) / 2
        loc[:, 1] = (b[:, 2] + b[:, 5]) / 2
        loc[:, 2] = (b[:, 3] - b[:, 0]) / 2
        loc[:, 3] = (b[:, 5] - b[:, 2]) / 2
        loc[:, 4] = 0.0
        loc[:, 5] = b[:, 1]
        loc[:, 6] = b[:, 4]
        r = np.hypot(loc[:, 2], loc[:, 3])
        lo = (loc[:, :2] - r[:, None]).min(0)
        hi = (loc[:, :2] + r[:, None]).max(0)
        c = (lo + hi) / 2
        rad = float(np.max(np.hypot(*(loc[:, :2] - c).T) + r))
        g = (loc, c, rad, 0.0)
        _GEOM[model.model_id] = g
    return g


def world_boxes(model: ObjectModel, pose: Pose) -> np.ndarray:
    """Collision boxes of a placed model: ``[B, 7]`` = (cx, cz, hx, hz, theta, y0, y1)."""
    loc = _geom(model)[0]
    s = pose.s
    c, sn = math.cos(pose.theta), math.sin(pose.theta)
    # R_y(theta) on (x, 0, z): x' = c x + s z, z' = -s x + c z.
    out = loc * s
    out[:, 0] = (c * loc[:, 0] + sn * loc[:, 1]) * s + pose.x
    out[:, 1] = (-sn * loc[:, 0] + c * loc[:, 1]) * s + pose.z
    out[:, 4] = pose.theta
    return out


def _world_circle(model: ObjectModel, pose: Pose) -> tuple[float, float, float]:
    _, cc, rad, _ = _geom(model)
    c, sn = math.cos(pose.theta), math.sin(pose.theta)
    return (pose.x + pose.s * (c * cc[0] + sn * cc[1]),
            pose.z + pose.s * (-sn * cc[0] + c * cc[1]), pose.s * rad)


def _pair_overlap(A: np.ndarray, B: np.ndarray, clearance: float) -> np.ndarray:
    """``[len(A), len(B)]`` bool: boxes overlap (separating-axis test in the floor plane).

    A bounding-circle test prunes most pairs before the exact test.
    """
    yo = (A[:, None, 5] < B[None, :, 6] + clearance) & (B[None, :, 5] < A[:, None, 6] + clearance)
    ra = np.hypot(A[:, 2], A[:, 3])
    rb = np.hypot(B[:, 2], B[:, 3])
    d = B[None, :, :2] - A[:, None, :2]
    near = yo & ((d ** 2).sum(-1) < (ra[:, None] + rb[None, :] + clearance) ** 2)
    if not near.any():
        return near
    ia, ib = np.nonzero(near)
    a, b = A[ia], B[ib]
    dx, dz = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    ca, sa, cb, sb = np.cos(a[:, 4]), np.sin(a[:, 4]), np.cos(b[:, 4]), np.sin(b[:, 4])
    # Box axes in (x, z): ex = (c, -s), ez = (s, c); separating axes are the four box axes.
    sep = np.zeros(len(ia), bool)
    for nx, nz in ((ca, -sa), (sa, ca), (cb, -sb), (sb, cb)):
        dist = np.abs(dx * nx + dz * nz)
        pa = a[:, 2] * np.abs(ca * nx - sa * nz) + a[:, 3] * np.abs(sa * nx + ca * nz)
        pb = b[:, 2] * np.abs(cb * nx - sb * nz) + b[:, 3] * np.abs(sb * nx + cb * nz)
        sep |= dist > pa + pb + clearance
    out = np.zeros_like(near)
    out[ia, ib] = ~sep
    return out


def boxes_collide(A: np.ndarray, B: np.ndarray, clearance: float = CLEARANCE) -> bool:
    """Whether any box of ``A`` overlaps any box of ``B`` (both from :func:`world_boxes`)."""
    if len(A) == 0 or len(B) == 0:
        return False
    return bool(_pair_overlap(A, B, clearance).any())


def interpenetrating_pairs(scene: Scene, clearance: float = 0.0) -> list[tuple[int, int]]:
    """Pairs of objects of a scene whose collision boxes overlap (empty for a valid layout)."""
    boxes = [world_boxes(model_from_id(o.model_id), o.pose) for o in scene.objects]
    out = []
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            if boxes_collide(boxes[i], boxes[j], clearance):
                out.append((i, j))
    return out


# ---------------------------------------------------------------- placement
@dataclass
class _Placed:
    model: ObjectModel
    pose: Pose
    boxes: np.ndarray


class _Layout:
    """Objects placed so far, in the layout's local frame."""

    def __init__(self, rng: np.random.Generator, pool: ModelPool) -> None:
        self.rng = rng
        self.pool = pool
        self.items: list[_Placed] = []
        self._all = np.zeros((0, 7))
        self._circles = np.zeros((0, 3))  # per object: centre x, z and radius of its boxes

    def fits(self, model: ObjectModel, pose: Pose) -> np.ndarray | None:
        cx, cz, r = _world_circle(model, pose)
        if self.items:
            C = self._circles
            d2 = (C[:, 0] - cx) ** 2 + (C[:, 1] - cz) ** 2
            near = np.nonzero(d2 < (C[:, 2] + r + CLEARANCE) ** 2)[0]
        else:
            near = ()
        b = world_boxes(model, pose)
        if len(near):
            other = np.concatenate([self.items[i].boxes for i in near])
            if _pair_overlap(b, other, CLEARANCE).any():
                return None
        return b

    def add(self, model: ObjectModel, pose: Pose) -> bool:
        b = self.fits(model, pose)
        if b is None:
            return False
        self.items.append(_Placed(model, pose, b))
        self._all = np.concatenate([self._all, b])
        self._circles = np.concatenate([self._circles, [_world_circle(model, pose)]])
        return True

    def add_retreating(self, model: ObjectModel, x: float, z: float, theta: float, s: float,
                       back: tuple[float, float], step: float = 0.03, max_steps: int = 25) -> bool:
        """Place at (x, z), moving along ``back`` (a unit floor vector) until it fits."""
        for k in range(max_steps):
            p = Pose(x + back[0] * step * k, z + back[1] * step * k, theta, s)
            if self.add(model, p):
                return True
        return False


def _facing(nx: float, nz: float) -> float:
    """Azimuth whose front faces the floor direction ``-(nx, nz)`` (toward a centre)."""
    return math.atan2(nx, nz)


def _chair_against(L: _Layout, chair: ObjectModel, s: float, cx: float, cz: float, nx: float,
                   nz: float, half: float, offset: float, push_in: bool, jitter_deg: float) -> bool:
    """A chair facing a table side with outward normal n at distance ``half`` from the centre."""
    rng = L.rng
    tx, tz = -nz, nx  # tangent
    d = s * chair.dims[2] / 2
    push = rng.uniform(0.25, 0.45) if push_in else rng.uniform(-0.45, 0.05)
    r = half + d - push
    x, z = cx + nx * r + tx * offset, cz + nz * r + tz * offset
    th = _facing(nx, nz) + math.radians(rng.normal(0, jitter_deg))
    return L.add_retreating(chair, x, z, th, s, (nx, nz))


def _dining(L: _Layout) -> None:
    rng = L.rng
    table = L.pool.sample("table", rng, "dining")
    L.add(table, Pose(0.0, 0.0, 0.0, 1.0))
    w, _, d = table.dims
    chair = L.pool.sample("chair", rng, ("four_leg_open", "four_leg_solid", "armchair", "shell",
                                        "stacking", "four_leg_open"))
    second = L.pool.sample("chair", rng, chair.style) if rng.random() < 0.3 else chair
    s = rng.uniform(0.95, 1.05)
    cw = s * chair.dims[0]
    per_side = max(1, int((w - 0.1) // (cw + 0.12)))
    per_end = 1 if d < cw * 2.2 else 2
    slots = []
    for nz in (-1.0, 1.0):
        for i in range(per_side):
            off = (i - (per_side - 1) / 2) * (w / per_side)
            slots.append((0.0, nz, d / 2, off))
    for nx in (-1.0, 1.0):
        for i in range(per_end):
            off = (i - (per_end - 1) / 2) * (d / per_end)
            slots.append((nx, 0.0, w / 2, off))
    n = int(rng.integers(2, min(10, len(slots)) + 1))
    order = rng.permutation(len(slots))[:n]
    all_in = rng.random() < 0.3
    for k in order:
        nx, nz, half, off = slots[k]
        m = chair if rng.random() < 0.8 else second
        push_in = all_in or rng.random() < 0.45
        _chair_against(L, m, s, 0.0, 0.0, nx, nz, half, off + rng.normal(0, 0.03), push_in, 6.0)


def _rows(L: _Layout) -> None:
    rng = L.rng
    chair = L.pool.sample("chair", rng, ("stacking", "four_leg_open", "four_leg_solid", "shell",
                                        "armchair", "office"))
    s = rng.uniform(0.95, 1.05)
    n_rows, n_cols = int(rng.integers(1, 5)), int(rng.integers(2, 9))
    gap_x = rng.uniform(0.02, 0.35)
    sx = s * chair.dims[0] + gap_x
    with_tables = rng.random() < 0.25
    facing = n_rows >= 2 and not with_tables and rng.random() < 0.25
    sz = s * chair.dims[2] + (rng.uniform(0.5, 0.8) if with_tables else rng.uniform(0.25, 0.6))
    drop = rng.uniform(0.0, 0.25)
    jit = rng.uniform(1.0, 8.0)
    desk = L.pool.sample("table", rng, "desk") if with_tables else None
    for r in range(n_rows):
        z0 = r * sz
        theta0 = 0.0
        if facing and r >= n_rows / 2:
            z0 += rng.uniform(0.6, 1.4)
            theta0 = math.pi
        if desk is not None:
            # Long table strip in front (-z) of the row.
            n_desks = max(1, int(round(n_cols * sx / desk.dims[0])))
            for k in range(n_desks):
                x = (k - (n_desks - 1) / 2) * desk.dims[0] * 1.001
                L.add(desk, Pose(x, z0 - s * chair.dims[2] / 2 - desk.dims[2] / 2 + 0.2, math.pi, 1.0))
        for c in range(n_cols):
            if rng.random() < drop:
                continue
            x = (c - (n_cols - 1) / 2) * sx + rng.normal(0, 0.02 * jit / 4)
            z = z0 + rng.normal(0, 0.02 * jit / 4)
            th = theta0 + math.radians(rng.normal(0, jit))
            back = (0.0, 1.0) if theta0 == 0 else (0.0, -1.0)
            L.add_retreating(chair, x, z, th, s, back, step=0.03, max_steps=12)


def _desks(L: _Layout) -> None:
    rng = L.rng
    desk = L.pool.sample("table", rng, "desk")
    chair_style = ("office", "office", "four_leg_open", "stacking", "four_leg_solid")
    chair = L.pool.sample("chair", rng, chair_style)
    w, _, d = desk.dims
    pods = rng.random() < 0.4
    n_rows, n_cols = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    aisle = rng.uniform(0.9, 1.6)
    for r in range(n_rows):
        for c in range(n_cols):
            x = c * (w + (rng.uniform(0.0, 0.8) if not pods else 0.002))
            if pods:
                z = r * (2 * d + 2 * aisle)
                units = [(x, z - d / 2, math.pi), (x, z + d / 2, 0.0)]
            else:
                units = [(x, r * (d + aisle), 0.0)]
            for ux, uz, th in units:
                if not L.add(desk, Pose(ux, uz, th, 1.0)):
                    continue
                if rng.random() < 0.1:
                    continue  # empty desk
                m = chair if rng.random() < 0.85 else L.pool.sample("chair", rng, chair_style)
                # The desk's front (-z in its frame) is where one sits.
                nx, nz = -math.sin(th), -math.cos(th)
                pulled = rng.random() < 0.5
                jitter = 25.0 if (pulled and m.style == "office") else 5.0
                _chair_against(L, m, 1.0, ux, uz, nx, nz, d / 2, rng.normal(0, 0.08), not pulled,
                               jitter)


def _lounge(L: _Layout) -> None:
    rng = L.rng
    table = L.pool.sample("table", rng, "coffee")
    L.add(table, Pose(0.0, 0.0, 0.0, 1.0))
    w, _, d = table.dims
    sofa = L.pool.sample("sofa", rng)
    gap = rng.uniform(0.35, 0.6)
    L.add_retreating(sofa, 0.0, d / 2 + gap + sofa.dims[2] / 2, 0.0, 1.0, (0.0, 1.0))
    style = ("armchair", "armchair", "shell", "four_leg_solid")
    n = int(rng.integers(1, 4))
    sides = [(-1.0, 0.0, w / 2), (1.0, 0.0, w / 2), (0.0, -1.0, d / 2)]
    chair = L.pool.sample("chair", rng, style)
    for k in rng.permutation(3)[:n]:
        nx, nz, half = sides[k]
        m = chair if rng.random() < 0.7 else L.pool.sample("chair", rng, style)
        # Lounge chairs stand off the coffee table and angle towards the sofa a little.
        _chair_against(L, m, 1.0, 0.0, 0.0, nx, nz, half + rng.uniform(0.25, 0.5),
                       rng.normal(0, 0.1), False, 15.0)
    if rng.random() < 0.5:
        L.add_retreating(L.pool.sample("plant", rng), rng.choice([-1, 1]) * (sofa.dims[0] / 2 + 0.4),
                         d / 2 + gap + 0.2, rng.uniform(-np.pi, np.pi), 1.0, (0.0, 1.0))


def _stacks(L: _Layout) -> None:
    rng = L.rng
    chair = L.pool.sample("chair", rng, "stacking")
    s = rng.uniform(0.97, 1.03)
    n_blocks = 1 if rng.random() < 0.7 else 2
    for b in range(n_blocks):
        n_rows, n_cols = int(rng.integers(1, 4)), int(rng.integers(2, 7))
        bx = b * (n_cols * s * chair.dims[0] + rng.uniform(0.4, 1.0))
        th0 = 0.0 if rng.random() < 0.7 else math.pi
        gx, gz = rng.uniform(0.01, 0.03), rng.uniform(0.01, 0.04)
        for r in range(n_rows):
            for c in range(n_cols):
                if rng.random() < 0.08:
                    continue
                # Packed as tightly as the chairs' boxes allow (a few mm to 3 cm apart).
                x = bx + c * (s * chair.dims[0] + gx)
                z = r * (s * chair.dims[2] + gz)
                th = th0 + math.radians(rng.normal(0, 1.0))
                L.add_retreating(chair, x, z, th, s, (0.0, 1.0), step=0.01, max_steps=4)


def _circle(L: _Layout) -> None:
    rng = L.rng
    chair = L.pool.sample("chair", rng, ("stacking", "four_leg_open", "four_leg_solid", "shell"))
    s = rng.uniform(0.95, 1.05)
    n = int(rng.integers(5, 13))
    spacing = s * chair.dims[0] + rng.uniform(0.1, 0.45)
    radius = max(n * spacing / (2 * math.pi), 0.9)
    a0 = rng.uniform(0, 2 * math.pi)
    for i in range(n):
        if rng.random() < 0.1:
            continue
        a = a0 + 2 * math.pi * i / n + rng.normal(0, 0.03)
        nx, nz = math.sin(a), math.cos(a)
        rr = radius + rng.normal(0, 0.05)
        th = _facing(nx, nz) + math.radians(rng.normal(0, 6))
        L.add_retreating(chair, nx * rr, nz * rr, th, s, (nx, nz), step=0.03, max_steps=10)


_FAMILY_FUNCS = {"dining": _dining, "rows": _rows, "desks": _desks, "lounge": _lounge,
                 "stacks": _stacks, "circle": _circle}


def _clutter(L: _Layout, lo: np.ndarray, hi: np.ndarray) -> None:
    rng = L.rng
    n = int(rng.integers(0, 4))
    for _ in range(n):
        cls = str(rng.choice(["plant", "partition", "sofa", "table", "chair"], p=[0.35, 0.2, 0.15, 0.1, 0.2]))
        m = L.pool.sample(cls, rng)
        for _try in range(8):
            x = rng.uniform(lo[0] - 1.2, hi[0] + 1.2)
            z = rng.uniform(lo[1] - 1.2, hi[1] + 1.2)
            th = rng.choice([0, 0.5 * np.pi, np.pi, 1.5 * np.pi]) + rng.normal(0, 0.1) \
                if cls in ("partition", "sofa", "table") else rng.uniform(-np.pi, np.pi)
            if L.add(m, Pose(float(x), float(z), float(th), 1.0)):
                break


def _extent(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.hypot(b[:, 2], b[:, 3])
    return (np.array([np.min(b[:, 0] - r), np.min(b[:, 1] - r)]),
            np.array([np.max(b[:, 0] + r), np.max(b[:, 1] + r)]))


def _second_group(L: _Layout, family: str, lo: np.ndarray, hi: np.ndarray) -> None:
    """A second group of the same family beside the first (two dining sets in a restaurant,
    two blocks of rows), turned by a multiple of 90 degrees; what does not fit is left out."""
    rng = L.rng
    L2 = _Layout(rng, L.pool)
    _FAMILY_FUNCS[family](L2)
    if not L2.items:
        return
    lo2, hi2 = _extent(L2._all)
    rot = float(rng.integers(4)) * math.pi / 2
    c, s = math.cos(rot), math.sin(rot)
    gap = rng.uniform(0.4, 1.5)
    side = rng.integers(4)
    half2 = (hi2 - lo2) / 2
    r2 = float(np.max(half2))
    if side == 0:
        target = np.array([hi[0] + gap + r2, rng.uniform(lo[1], hi[1])])
    elif side == 1:
        target = np.array([lo[0] - gap - r2, rng.uniform(lo[1], hi[1])])
    elif side == 2:
        target = np.array([rng.uniform(lo[0], hi[0]), hi[1] + gap + r2])
    else:
        target = np.array([rng.uniform(lo[0], hi[0]), lo[1] - gap - r2])
    centre2 = (lo2 + hi2) / 2
    for it in L2.items:
        x, z = it.pose.x - centre2[0], it.pose.z - centre2[1]
        L.add(it.model, Pose(c * x + s * z + target[0], -s * x + c * z + target[1],
                             float(_wrap(it.pose.theta + rot)), it.pose.s))


def _as_rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def generate_scene(seed: int | np.random.Generator | None = None, family: str | None = None,
                   families: Sequence[str] = TRAIN_FAMILIES, pool: ModelPool | None = None,
                   clutter: bool = True) -> Scene:
    """One layout (no room yet; :func:`fit_room` adds one around a camera).

    Parameters
    ----------
    seed : int or Generator
    family : str, optional
        One of :data:`FAMILIES`; drawn uniformly from ``families`` when omitted.
    families : sequence of str
        Families to draw from (default :data:`TRAIN_FAMILIES`, i.e. not the held-out one).
    pool : ModelPool, optional
        Models to draw from (default: a pool with seed 0).
    clutter : bool
        Add occluders and stray chairs around the group.

    Examples
    --------
    >>> sc = generate_scene(3, family="dining")
    >>> sc.layout, len(sc.of_class("table")) >= 1
    ('dining', True)
    """
    rng = _as_rng(seed)
    for f in [family] if family is not None else families:
        if f not in FAMILIES:
            raise ValueError(f"unknown layout family {f!r}; known: {list(FAMILIES)}")
    if family is None:
        family = families[int(rng.integers(len(families)))]
    pool = pool or _default_pool()
    L = _Layout(rng, pool)
    _FAMILY_FUNCS[family](L)
    if not L.items:  # every family places at least its first object; guard anyway
        raise LayoutError(f"layout {family} placed nothing")
    lo, hi = _extent(L._all)
    if rng.random() < SECOND_GROUP_P:
        _second_group(L, family, lo, hi)
        lo, hi = _extent(L._all)
    if clutter:
        _clutter(L, lo, hi)
    # Turn the group by a multiple of 90 degrees (rooms are axis-aligned) plus a little jitter,
    # and centre it near the origin.
    rot = float(rng.integers(4)) * math.pi / 2 + float(rng.normal(0, 0.03))
    c, s = math.cos(rot), math.sin(rot)
    centre = (lo + hi) / 2
    objs = []
    for it in L.items:
        x, z = it.pose.x - centre[0], it.pose.z - centre[1]
        p = Pose(c * x + s * z, -s * x + c * z, float(_wrap(it.pose.theta + rot)), it.pose.s)
        m = it.model
        objs.append(SceneObject(m.cls, p, m.dims, m.model_id, m.style))
    return Scene(tuple(objs), None, family, None if isinstance(seed, np.random.Generator) else seed)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


_POOL: ModelPool | None = None


def _default_pool() -> ModelPool:
    global _POOL
    if _POOL is None:
        _POOL = ModelPool(0)
    return _POOL


def scene_database(n: int, seed: int = 0, families: Sequence[str] = TRAIN_FAMILIES,
                   pool_seed: int | None = None, progress: bool = True) -> list[Scene]:
    """``n`` layouts (no images): the fast mode for learning pair priors.

    Scene ``i`` is ``generate_scene(np.random.default_rng([seed, i]))``, so any prefix of a
    database is reproducible. The default ``families`` leave out :data:`HELD_OUT_FAMILY`.
    """
    pool = ModelPool(seed if pool_seed is None else pool_seed)
    out = []
    for i in tqdm(range(n), desc="layouts", disable=not progress, unit="scene"):
        sc = generate_scene(np.random.default_rng([seed, i]), families=families, pool=pool)
        out.append(Scene(sc.objects, sc.room, sc.layout, i))
    return out


# ---------------------------------------------------------------- camera and room
def sample_camera(scene: Scene, rng: np.random.Generator, width: int = 320, height: int = 240,
                  eye_height: tuple[float, float] = (1.6, 2.0)) -> Camera:
    """A camera that looks at the scene's objects from a random side.

    Eye height uniform in ``eye_height`` (the pipeline assumes 1.8 m), horizontal field of view
    50-70 degrees, pitch aimed at the group (5-45 degrees down), roll within +-4 degrees.
    """
    # Aim at the chairs (the clutter may fall outside the view).
    xz = scene.poses("chair")[:, :2]
    if len(xz) == 0:
        xz = scene.poses()[:, :2]
    c = (xz.min(0) + xz.max(0)) / 2
    rad = max(0.6, float(np.max(np.linalg.norm(xz - c, axis=1))) + 0.4)
    fov = rng.uniform(50, 70)
    yaw = rng.uniform(-math.pi, math.pi)
    dist = rad / math.tan(math.radians(fov) / 2) * rng.uniform(0.45, 0.95) + rng.uniform(0.2, 0.8)
    dist = max(dist, 1.6)
    h = rng.uniform(*eye_height)
    pos = c - dist * np.array([math.sin(yaw), math.cos(yaw)])
    aim_y = rng.uniform(0.2, 0.6)
    pitch = math.degrees(math.atan2(h - aim_y, dist)) + rng.normal(0, 3)
    pitch = float(np.clip(pitch, 5, 45))
    yaw_j = yaw + math.radians(rng.normal(0, 5))
    roll = float(np.clip(rng.normal(0, 1.5), -4, 4))
    return Camera.look(height_m=h, pitch_deg=pitch, roll_deg=roll, yaw_deg=math.degrees(yaw_j),
                       fov_deg=fov, width=width, height=height, x=float(pos[0]), z=float(pos[1]))


def fit_room(scene: Scene, camera: Camera, rng: np.random.Generator) -> Scene:
    """The scene with an axis-aligned room around its objects and the camera."""
    corners = [world_boxes(model_from_id(o.model_id), o.pose) for o in scene.objects]
    b = np.concatenate(corners)
    r = np.hypot(b[:, 2], b[:, 3])
    lo = np.minimum(np.min(b[:, :2] - r[:, None], 0), camera.center[[0, 2]] - 0.3)
    hi = np.maximum(np.max(b[:, :2] + r[:, None], 0), camera.center[[0, 2]] + 0.3)
    m = rng.uniform(0.05, 1.5, 4)
    room = Room(float(lo[0] - m[0]), float(hi[0] + m[1]), float(lo[1] - m[2]), float(hi[1] + m[3]),
                float(rng.uniform(2.5, 3.2)))
    return Scene(scene.objects, room, scene.layout, scene.seed)


def save_scene_database(scenes_: Sequence[Scene], path: str | Path) -> None:
    """Write layouts as JSON lines (one ``seethrough.scene`` document per line)."""
    with open(path, "w") as f:
        for sc in scenes_:
            f.write(json.dumps(sc.to_dict(), sort_keys=True, separators=(",", ":")) + "\n")


def load_scene_database(path: str | Path) -> list[Scene]:
    """Read :func:`save_scene_database` output; errors name the line."""
    out = []
    with open(path) as f:
        for i, line in enumerate(f):
            if line.strip():
                out.append(Scene.from_dict(json.loads(line), where=f"{path}:{i + 1}"))
    return out
