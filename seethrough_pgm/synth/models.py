"""Procedural object models: triangle meshes with labelled 3D keypoints.

Every model stands on the floor (y = 0) in its own frame, faces -z (its right side is +x) and
is centred on its bounding box in x and z, in metres. A model is reproducible from its id
``"{cls}/{style}/{seed}"`` (:func:`model_from_id`), so scene files need not store meshes.

Chairs come in the styles of :data:`CHAIR_STYLES`; proportions are drawn from the statistics
measured on KeypointNet's chairs (``seethrough_pgm/data/chair_proportions.json``, made by
``seethrough_pgm.synth.calibrate``). Tables (:data:`TABLE_STYLES`) carry 8 keypoints; sofas,
plants and partitions are occluders without keypoints.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
from dataclasses import dataclass

import numpy as np

from seethrough_pgm.paths import DATA_DIR
from seethrough_pgm.synth import distractors as _distractors

__all__ = [
    "CHAIR_KEYPOINTS",
    "CHAIR8",
    "TABLE_KEYPOINTS",
    "KEYPOINTS",
    "CLASSES",
    "STYLES",
    "CHAIR_STYLES",
    "TABLE_STYLES",
    "PART_NAMES",
    "ObjectModel",
    "generate_model",
    "model_from_id",
    "model_database",
    "keypoint_subset",
    "chair_proportions",
]

#: The 10 standard chair keypoints, in the team's fixed order.
CHAIR_KEYPOINTS: tuple[str, ...] = (
    "back_top_left", "back_top_right",
    "seat_rear_left", "seat_rear_right",
    "seat_front_left", "seat_front_right",
    "leg_front_left", "leg_front_right",
    "leg_rear_left", "leg_rear_right",
)
#: The chair class's 8 keypoints: all but the two rear seat corners.
CHAIR8: tuple[str, ...] = tuple(n for n in CHAIR_KEYPOINTS if not n.startswith("seat_rear"))
#: The 8 table keypoints.
TABLE_KEYPOINTS: tuple[str, ...] = (
    "top_front_left", "top_front_right", "top_rear_left", "top_rear_right",
    "leg_front_left", "leg_front_right", "leg_rear_left", "leg_rear_right",
)
#: Keypoints each class's models carry (occluders carry none).
KEYPOINTS: dict[str, tuple[str, ...]] = {
    "chair": CHAIR_KEYPOINTS,
    "table": TABLE_KEYPOINTS,
    "sofa": (),
    "plant": (),
    "partition": (),
    "clutter": (),  # synth-2 distractors (synth.distractors); appended: earlier ids unchanged
}
CLASSES: tuple[str, ...] = tuple(KEYPOINTS)
CHAIR_STYLES: tuple[str, ...] = (
    "four_leg_open",   # wooden four-legged chair, open (slatted) back
    "four_leg_solid",  # four legs, solid back panel
    "armchair",        # with armrests, sometimes upholstered sides
    "stacking",        # thin metal tube legs, flat plastic seat and back
    "shell",           # curved one-piece shell on thin metal legs
    "stool_back",      # bar stool with a low back and a footrest
    "office",          # on a column with a five-spoke base
)
TABLE_STYLES: tuple[str, ...] = ("dining", "desk", "coffee")
STYLES: dict[str, tuple[str, ...]] = {
    "chair": CHAIR_STYLES,
    "table": TABLE_STYLES,
    "sofa": ("two_seat", "three_seat"),
    "plant": ("potted",),
    "partition": ("panel",),
    "clutter": _distractors.CLUTTER_STYLES,
}
#: Material slots of mesh faces (the renderer gives each slot of each object a material).
PART_NAMES: tuple[str, ...] = ("frame", "seat", "back", "metal", "fabric", "pot", "leaf", "top")
_P = {n: i for i, n in enumerate(PART_NAMES)}


def keypoint_subset(names: tuple[str, ...] | list[str], cls: str = "chair") -> np.ndarray:
    """Indices of ``names`` in the class's full keypoint list (e.g. ``CHAIR8`` -> 8 indices).

    Raises
    ------
    ValueError
        For a name the class does not have.
    """
    full = KEYPOINTS[cls]
    bad = [n for n in names if n not in full]
    if bad:
        raise ValueError(f"unknown {cls} keypoint(s) {bad}; known: {list(full)}")
    return np.array([full.index(n) for n in names], int)


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A generated model (read-only arrays).

    Attributes
    ----------
    cls, style, model_id : str
    vertices : float64 [V, 3]
    faces : int32 [F, 3]
    parts : int8 [F]
        Material slot of each face (index into :data:`PART_NAMES`).
    keypoints : float64 [K, 3]
        In the order of ``keypoint_names``.
    keypoint_names : tuple of str
    dims : tuple (width x, height y, depth z) of the bounding box, metres.
    params : dict
        The sampled proportions (for inspection).
    collision : float64 [B, 6]
        Coarse boxes (lo xyz, hi xyz) in the object frame that scene layouts keep apart.
    """

    cls: str
    style: str
    model_id: str
    vertices: np.ndarray
    faces: np.ndarray
    parts: np.ndarray
    keypoints: np.ndarray
    keypoint_names: tuple[str, ...]
    dims: tuple[float, float, float]
    params: dict
    collision: np.ndarray

    def keypoint(self, name: str) -> np.ndarray:
        """One keypoint by name."""
        return self.keypoints[self.keypoint_names.index(name)]

    def keypoints_of(self, names: tuple[str, ...]) -> np.ndarray:
        """Keypoints ``[len(names), 3]`` in the given order (e.g. :data:`CHAIR8`)."""
        return self.keypoints[keypoint_subset(names, self.cls)]


# ---------------------------------------------------------------- mesh building
class _Mesh:
    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.p: list[np.ndarray] = []
        self.boxes: list[np.ndarray] = []
        self.n = 0

    def add(self, v: np.ndarray, f: np.ndarray, part: str) -> None:
        v = np.asarray(v, float)
        f = np.asarray(f, int)
        self.v.append(v)
        self.f.append(f + self.n)
        self.p.append(np.full(len(f), _P[part], np.int8))
        self.boxes.append(np.concatenate([v.min(0), v.max(0)]))
        self.n += len(v)

    def box(self, lo, hi, part: str) -> None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        c = np.array(list(itertools.product((0, 1), repeat=3)), float)
        self.add(lo + c * (hi - lo), _BOX_FACES, part)

    def quad_box(self, corners_bottom: np.ndarray, corners_top: np.ndarray, part: str) -> None:
        """A hexahedron from 4 bottom and 4 top corners (in box-corner order 00,01,11,10)."""
        b, t = np.asarray(corners_bottom, float), np.asarray(corners_top, float)
        # _BOX_FACES indexes corners as (x, y, z) bits; map bottom/top quads to that order.
        v = np.empty((8, 3))
        order = [(0, 0), (0, 1), (1, 0), (1, 1)]  # (x bit, z bit) for quad corners 0..3
        quad_idx = {(0, 0): 0, (0, 1): 1, (1, 1): 2, (1, 0): 3}
        for xb, zb in order:
            v[xb * 4 + 0 * 2 + zb] = b[quad_idx[(xb, zb)]]
            v[xb * 4 + 1 * 2 + zb] = t[quad_idx[(xb, zb)]]
        self.add(v, _BOX_FACES, part)

    def tube(self, p0, p1, r: float, part: str, n: int = 8, square: bool = False) -> None:
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        axis = p1 - p0
        L = np.linalg.norm(axis)
        a = axis / L
        ref = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 0, 1.0])
        u = np.cross(a, ref)
        u /= np.linalg.norm(u)
        w = np.cross(a, u)
        if square:
            n = 4
            ang = np.arange(4) * (np.pi / 2) + np.pi / 4
            rr = r * math.sqrt(2)
        else:
            ang = np.arange(n) * (2 * np.pi / n)
            rr = r
        ring = rr * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w)
        v = np.concatenate([p0 + ring, p1 + ring, [p0, p1]])
        i = np.arange(n)
        j = (i + 1) % n
        side = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
        caps = np.concatenate([np.stack([np.full(n, 2 * n), j, i], 1),
                               np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)])
        self.add(v, np.concatenate([side, caps]), part)

    def surface(self, S: np.ndarray, part: str) -> None:
        """A grid surface ``S[nu, nv, 3]`` (single sheet; the renderer draws both sides)."""
        nu, nv = S.shape[:2]
        idx = np.arange(nu * nv).reshape(nu, nv)
        a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
        c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
        self.add(S.reshape(-1, 3), f, part)

    def blob(self, c, r, part: str, rng: np.random.Generator, n: int = 6) -> None:
        """A lumpy closed sphere (foliage)."""
        th = np.linspace(0, np.pi, n + 1)
        ph = np.linspace(0, 2 * np.pi, 2 * n + 1)
        T, Ph = np.meshgrid(th, ph, indexing="ij")
        rad = 1 + 0.18 * rng.standard_normal(T.shape)
        rad[:, -1] = rad[:, 0]
        rad[0, :] = rad[0, 0]
        rad[-1, :] = rad[-1, 0]
        S = np.stack([np.sin(T) * np.cos(Ph), np.cos(T), np.sin(T) * np.sin(Ph)], -1)
        self.surface(np.asarray(c) + S * rad[..., None] * np.asarray(r), part)

    def build(self):
        return (np.concatenate(self.v), np.concatenate(self.f).astype(np.int32),
                np.concatenate(self.p), np.array(self.boxes))


_BOX_FACES = np.array([
    [0, 1, 3], [0, 3, 2],  # x = lo
    [4, 6, 7], [4, 7, 5],  # x = hi
    [0, 4, 5], [0, 5, 1],  # y = lo
    [2, 3, 7], [2, 7, 6],  # y = hi
    [0, 2, 6], [0, 6, 4],  # z = lo
    [1, 5, 7], [1, 7, 3],  # z = hi
])


# ---------------------------------------------------------------- proportions
@functools.lru_cache(maxsize=1)
def chair_proportions() -> dict:
    """Calibrated chair proportions (``seethrough_pgm/data/chair_proportions.json``)."""
    return json.loads((DATA_DIR / "chair_proportions.json").read_text())


def _sample_proportions(rng: np.random.Generator) -> dict[str, float]:
    """Draw correlated proportions from the calibrated Gaussian, kept within its 2-98 %."""
    cal = chair_proportions()
    mean, std = np.array(cal["mean"]), np.array(cal["std"])
    corr = np.array(cal["corr"])
    L = np.linalg.cholesky(corr + 1e-6 * np.eye(len(mean)))
    lo, hi = np.array(cal["p02"]), np.array(cal["p98"])
    for _ in range(20):
        x = mean + std * (L @ rng.standard_normal(len(mean)))
        if np.all((x >= lo) & (x <= hi)):
            break
    else:  # resample each coordinate uniformly in range (rare)
        x = rng.uniform(lo, hi)
    return dict(zip(cal["params"], x.tolist(), strict=True))


# ---------------------------------------------------------------- chairs
def _seat_frame(p: dict, seat_h: float):
    """Seat top corners (dict name -> xyz) from proportions; rear corners at +z."""
    d = p["seat_depth"]
    zf, zr = -d / 2, d / 2
    yf, yr = seat_h, seat_h + p["seat_slope"]
    wf, wr = p["seat_width_front"], p["seat_width_rear"]
    return {
        "seat_front_left": np.array([-wf / 2, yf, zf]),
        "seat_front_right": np.array([wf / 2, yf, zf]),
        "seat_rear_left": np.array([-wr / 2, yr, zr]),
        "seat_rear_right": np.array([wr / 2, yr, zr]),
    }


def _back_top(p: dict, seat: dict, back_h: float) -> dict:
    zr = seat["seat_rear_left"][2]
    yr = seat["seat_rear_left"][1]
    bw = p["back_width"]
    y = yr + back_h
    z = zr + p["back_lean"]
    return {"back_top_left": np.array([-bw / 2, y, z]), "back_top_right": np.array([bw / 2, y, z])}


def _legs_bottom(p: dict, seat: dict) -> dict:
    zf = seat["seat_front_left"][2] - p["leg_front_out"]
    zr = seat["seat_rear_left"][2] + p["leg_rear_out"]
    wf, wr = p["leg_width_front"], p["leg_width_rear"]
    return {
        "leg_front_left": np.array([-wf / 2, 0.0, zf]),
        "leg_front_right": np.array([wf / 2, 0.0, zf]),
        "leg_rear_left": np.array([-wr / 2, 0.0, zr]),
        "leg_rear_right": np.array([wr / 2, 0.0, zr]),
    }


def _seat_slab(m: _Mesh, seat: dict, thick: float, part: str, overhang: float = 0.0) -> None:
    c = [seat["seat_front_left"], seat["seat_rear_left"], seat["seat_rear_right"],
         seat["seat_front_right"]]
    top = np.array(c)
    bottom = top - [0, thick, 0]
    m.quad_box(bottom, top, part)


def _inset(pt: np.ndarray, toward: np.ndarray, by: float) -> np.ndarray:
    d = toward - pt
    d[1] = 0
    n = np.linalg.norm(d)
    return pt + d / n * by if n > 0 else pt


def _four_legs(m: _Mesh, seat: dict, legs: dict, top_y_off: float, r: float, part: str,
               square: bool, skip_rear: bool = False) -> None:
    centre = np.mean([seat[k] for k in seat], 0)
    for side in ("front_left", "front_right", "rear_left", "rear_right"):
        if skip_rear and side.startswith("rear"):
            continue
        top = _inset(seat[f"seat_{side}"].copy(), centre, r * 1.2)
        top[1] -= top_y_off
        bot = legs[f"leg_{side}"].copy()
        m.tube(bot, top, r, part, square=square)


def _chair_four_leg(rng, p, style):
    m = _Mesh()
    seat_h = 0.45
    seat = _seat_frame(p, seat_h)
    back_h = p["back_height"]
    back = _back_top(p, seat, back_h)
    legs = _legs_bottom(p, seat)
    square = rng.random() < 0.6
    r = rng.uniform(0.014, 0.024)
    thick = rng.uniform(0.025, 0.05)
    upholstered = style == "armchair" and rng.random() < 0.4
    if upholstered:
        thick = rng.uniform(0.08, 0.14)
    _seat_slab(m, seat, thick, "fabric" if upholstered else "seat")
    _four_legs(m, seat, legs, thick, r, "frame", square)
    # Back: two posts from the rear seat corners to the back top corners.
    bl, br = back["back_top_left"], back["back_top_right"]
    sl, sr = seat["seat_rear_left"], seat["seat_rear_right"]
    post_r = r * rng.uniform(0.8, 1.0)
    pl = sl + np.array([post_r, -thick, -post_r])
    pr = sr + np.array([-post_r, -thick, -post_r])
    tl = bl + np.array([post_r, 0, 0])
    tr = br + np.array([-post_r, 0, 0])
    m.tube(pl, tl, post_r, "frame", square=square)
    m.tube(pr, tr, post_r, "frame", square=square)
    rail_h = rng.uniform(0.05, 0.12)
    solid = style == "four_leg_solid" or upholstered or (style == "armchair" and rng.random() < 0.5)
    if solid:
        lo_frac = rng.uniform(0.0, 0.45)
        lo_l, lo_r = sl + (bl - sl) * lo_frac, sr + (br - sr) * lo_frac
        t = rng.uniform(0.015, 0.04) if not upholstered else rng.uniform(0.06, 0.12)
        off = np.array([0, 0, t])
        m.quad_box(np.array([lo_l, lo_l + off, lo_r + off, lo_r]),
                   np.array([bl, bl + off, br + off, br]), "fabric" if upholstered else "back")
    else:
        # Top rail plus slats (horizontal or vertical spindles).
        m.quad_box(np.array([bl - [0, rail_h, 0], bl - [0, rail_h, -0.025],
                             br - [0, rail_h, -0.025], br - [0, rail_h, 0]]),
                   np.array([bl, bl + [0, 0, 0.025], br + [0, 0, 0.025], br]), "back")
        if rng.random() < 0.5:
            for f in np.linspace(0.3, 0.7, int(rng.integers(1, 3))):
                a, b = sl + (bl - sl) * f, sr + (br - sr) * f
                m.tube(a, b, rng.uniform(0.008, 0.014), "back", square=True)
        else:
            for f in np.linspace(0.25, 0.75, int(rng.integers(2, 5))):
                a = sl + (sr - sl) * f
                b = bl + (br - bl) * f - [0, rail_h, 0]
                m.tube(a, b, 0.008, "back", square=False, n=6)
    if rng.random() < 0.5:  # stretchers between legs
        h = rng.uniform(0.12, 0.2)
        for a, b in (("front_left", "rear_left"), ("front_right", "rear_right")):
            pa = legs[f"leg_{a}"] + (_inset(seat[f"seat_{a}"].copy(), np.zeros(3), 0) - legs[f"leg_{a}"]) * h / seat_h
            pb = legs[f"leg_{b}"] + (seat[f"seat_{b}"] - legs[f"leg_{b}"]) * h / seat_h
            m.tube(pa, pb, r * 0.5, "frame", square=square)
    if style == "armchair":
        arm_h = rng.uniform(0.18, 0.26)
        for side, sgn in (("left", -1), ("right", 1)):
            f = seat[f"seat_front_{side}"] + [0, 0, 0.04]
            rr = seat[f"seat_rear_{side}"] + (back[f"back_top_{side}"] - seat[f"seat_rear_{side}"]) * (arm_h / back_h)
            fa = f + [0, arm_h, 0]
            m.tube(f - [0, thick, 0], fa, r, "frame", square=square)
            w = rng.uniform(0.04, 0.07)
            m.quad_box(
                np.array([fa - [w / 2, 0, 0.03], rr - [w / 2, 0, 0], rr + [w / 2, 0, 0], fa + [w / 2, 0, -0.03]]),
                np.array([fa - [w / 2, -0.03, 0.03], rr - [w / 2, -0.03, 0], rr + [w / 2, -0.03, 0],
                          fa + [w / 2, 0.03, -0.03]]),
                "frame")
            if upholstered:  # side panel down to near the floor hides the legs partly
                lo = rng.uniform(0.05, 0.2)
                a, b = f + [sgn * 0.0, 0, 0], rr.copy()
                a[1] = b[1] = lo
                m.quad_box(np.array([a, b, b + [sgn * 0.05, 0, 0], a + [sgn * 0.05, 0, 0]]),
                           np.array([fa, rr, rr + [sgn * 0.05, 0, 0], fa + [sgn * 0.05, 0, 0]]),
                           "fabric")
    kp = {**seat, **back, **legs}
    return m, kp


def _chair_stacking(rng, p, style):
    m = _Mesh()
    seat_h = 0.45
    seat = _seat_frame(p, seat_h)
    legs = _legs_bottom(p, seat)
    # Stacking chairs splay their legs outwards so they nest.
    for k in legs:
        legs[k][0] *= rng.uniform(1.05, 1.15)
    back = _back_top(p, seat, p["back_height"])
    r = rng.uniform(0.008, 0.012)
    thick = rng.uniform(0.01, 0.02)
    _seat_slab(m, seat, thick, "seat")
    _four_legs(m, seat, legs, thick, r, "metal", square=False)
    # Frame tubes up the back and a panel on the upper part.
    sl, sr = seat["seat_rear_left"], seat["seat_rear_right"]
    bl, br = back["back_top_left"], back["back_top_right"]
    m.tube(legs["leg_rear_left"] * [1, 0, 1] + [0, 0, 0], sl - [0, thick, 0], r, "metal")
    m.tube(legs["leg_rear_right"] * [1, 0, 1], sr - [0, thick, 0], r, "metal")
    m.tube(sl, bl, r, "metal")
    m.tube(sr, br, r, "metal")
    lo = rng.uniform(0.3, 0.6)
    a, b = sl + (bl - sl) * lo, sr + (br - sr) * lo
    off = np.array([0, 0, 0.012])
    m.quad_box(np.array([a, a + off, b + off, b]), np.array([bl, bl + off, br + off, br]), "back")
    kp = {**seat, **back, **legs}
    return m, kp


def _chair_shell(rng, p, style):
    m = _Mesh()
    seat_h = rng.uniform(0.43, 0.47)
    d = p["seat_depth"]
    wf, wr, bw = p["seat_width_front"], p["seat_width_rear"], p["back_width"]
    back_h = p["back_height"]
    lean = max(p["back_lean"], 0.04)
    # Profile: seat from front (s=0) to rear (s=s_r), then an arc up to the back top (s=1).
    nu, nv = 14, 9
    s_r = 0.45
    s = np.linspace(0, 1, nu)
    v = np.linspace(-1, 1, nv)
    zs = np.where(s <= s_r, -d / 2 + d * s / s_r, 0)
    ys = np.where(s <= s_r, seat_h + 0.015 * np.sin(np.pi * s / s_r), 0)
    tb = np.clip((s - s_r) / (1 - s_r), 0, 1)
    zs = np.where(s > s_r, d / 2 + lean * np.sin(tb * np.pi / 2) ** 1.0 * 1.0 + 0.03 * np.sin(tb * np.pi), zs)
    ys = np.where(s > s_r, seat_h + back_h * (1 - np.cos(tb * np.pi / 2) * 0) * tb, ys)
    width = np.where(s <= s_r, wf + (wr - wf) * s / s_r, wr + (bw - wr) * tb)
    curl = rng.uniform(0.02, 0.05)
    S = np.empty((nu, nv, 3))
    S[..., 0] = width[:, None] / 2 * v[None]
    S[..., 1] = ys[:, None] + np.where(s <= s_r, curl, 0)[:, None] * v[None] ** 2
    S[..., 2] = zs[:, None] - np.where(s > s_r, curl * 1.5, 0)[:, None] * (v[None] ** 2)
    m.surface(S, "seat")
    ir = int(np.argmin(abs(s - s_r)))
    seat = {
        "seat_front_left": S[0, 0], "seat_front_right": S[0, -1],
        "seat_rear_left": S[ir, 0], "seat_rear_right": S[ir, -1],
    }
    back = {"back_top_left": S[-1, 0], "back_top_right": S[-1, -1]}
    legs = _legs_bottom(p, {k: seat[k] * [1, 0, 1] + [0, seat_h, 0] for k in seat})
    r = rng.uniform(0.007, 0.011)
    under = seat_h - 0.02
    centre = np.array([0, under, 0])
    if rng.random() < 0.5:  # legs meet under the seat (Eiffel-like)
        for k in legs:
            top = legs[k] * 0.45 + [0, under, 0]
            m.tube(legs[k], top * [1, 0, 1] + [0, under, 0], r, "metal")
    else:
        for k in legs:
            top = legs[k] * [0.85, 0, 0.85] + [0, under, 0]
            m.tube(legs[k], top, r, "metal")
    del centre
    kp = {**seat, **back, **legs}
    return m, kp


def _chair_stool(rng, p, style):
    m = _Mesh()
    seat_h = rng.uniform(0.62, 0.78)
    p = dict(p)
    p["seat_slope"] = 0.0
    p["seat_width_front"] = p["seat_width_rear"] = rng.uniform(0.36, 0.44)
    p["seat_depth"] = rng.uniform(0.34, 0.42)
    seat = _seat_frame(p, seat_h)
    back = _back_top(p | {"back_width": p["seat_width_rear"] * 0.95,
                          "back_lean": rng.uniform(0.0, 0.06)}, seat, rng.uniform(0.18, 0.35))
    splay = rng.uniform(0.03, 0.08)
    legs = {}
    for k, sk in (("leg_front_left", "seat_front_left"), ("leg_front_right", "seat_front_right"),
                  ("leg_rear_left", "seat_rear_left"), ("leg_rear_right", "seat_rear_right")):
        q = seat[sk].copy()
        q[1] = 0
        legs[k] = q + np.sign(q) * [splay, 0, splay]
    r = rng.uniform(0.01, 0.018)
    thick = rng.uniform(0.03, 0.06)
    metal = rng.random() < 0.5
    _seat_slab(m, seat, thick, "seat")
    _four_legs(m, seat, legs, thick, r, "metal" if metal else "frame", square=not metal)
    foot = rng.uniform(0.22, 0.32)
    pts = [legs[k] + (seat[sk] - legs[k]) * foot / seat_h for k, sk in
           (("leg_front_left", "seat_front_left"), ("leg_front_right", "seat_front_right"),
            ("leg_rear_right", "seat_rear_right"), ("leg_rear_left", "seat_rear_left"))]
    for i in range(4):
        m.tube(pts[i], pts[(i + 1) % 4], r * 0.7, "metal" if metal else "frame")
    sl, sr = seat["seat_rear_left"], seat["seat_rear_right"]
    bl, br = back["back_top_left"], back["back_top_right"]
    m.tube(sl, bl, r * 0.8, "metal" if metal else "frame")
    m.tube(sr, br, r * 0.8, "metal" if metal else "frame")
    band = rng.uniform(0.06, 0.12)
    off = np.array([0, 0, 0.015])
    m.quad_box(np.array([bl - [0, band, 0], bl - [0, band, 0] + off, br - [0, band, 0] + off,
                         br - [0, band, 0]]), np.array([bl, bl + off, br + off, br]), "back")
    kp = {**seat, **back, **legs}
    return m, kp


def _spoke_assignment(angles: np.ndarray) -> list[int]:
    """For the four leg directions (front-left, front-right, rear-left, rear-right), distinct
    spokes nearest to them (brute force over the 5P4 assignments)."""
    # Directions in the floor plane (x, z): front = -z, left = -x.
    targets = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]]) / math.sqrt(2)
    dirs = np.stack([np.cos(angles), np.sin(angles)], 1)
    cost = -(targets @ dirs.T)
    best, arg = np.inf, None
    for perm in itertools.permutations(range(len(angles)), 4):
        c = cost[range(4), perm].sum()
        if c < best:
            best, arg = c, perm
    return list(arg)


def _chair_office(rng, p, style):
    m = _Mesh()
    seat_h = rng.uniform(0.44, 0.52)
    p = dict(p)
    p["seat_slope"] = rng.uniform(-0.01, 0.02)
    p["seat_width_front"] = rng.uniform(0.46, 0.54)
    p["seat_width_rear"] = p["seat_width_front"] * rng.uniform(0.9, 1.0)
    p["seat_depth"] = rng.uniform(0.42, 0.5)
    seat = _seat_frame(p, seat_h)
    thick = rng.uniform(0.06, 0.1)
    _seat_slab(m, seat, thick, "fabric")
    back_h = rng.uniform(0.4, 0.65)
    gap = rng.uniform(0.06, 0.12)
    back = _back_top(p | {"back_width": p["seat_width_rear"] * rng.uniform(0.85, 1.0),
                          "back_lean": rng.uniform(0.06, 0.14)}, seat, back_h + gap)
    bl, br = back["back_top_left"], back["back_top_right"]
    zr = seat["seat_rear_left"][2]
    y0 = seat["seat_rear_left"][1] + gap
    lo_l = np.array([bl[0], y0, zr + 0.02])
    lo_r = np.array([br[0], y0, zr + 0.02])
    t = rng.uniform(0.05, 0.09)
    off = np.array([0, 0, t])
    m.quad_box(np.array([lo_l, lo_l + off, lo_r + off, lo_r]), np.array([bl, bl + off, br + off, br]),
               "fabric")
    # Stem from under the seat to the back.
    m.tube([0, seat_h - thick, zr - 0.05], [0, y0 + 0.05, zr + 0.04], 0.02, "metal", square=True)
    # Column and five-spoke base on casters.
    base_y = rng.uniform(0.08, 0.11)
    m.tube([0, base_y, 0], [0, seat_h - thick, 0], rng.uniform(0.022, 0.03), "metal")
    R = rng.uniform(0.28, 0.34)
    a0 = rng.uniform(0, 2 * np.pi / 5)
    ang = a0 + np.arange(5) * 2 * np.pi / 5
    ends = np.stack([R * np.cos(ang), np.full(5, 0.06), R * np.sin(ang)], 1)
    for e in ends:
        m.tube([0, base_y, 0], e, 0.018, "metal", square=True)
        m.box(e + [-0.02, -0.06, -0.02], e + [0.02, -0.005, 0.02], "frame")
    legs_idx = _spoke_assignment(ang)
    names = ("leg_front_left", "leg_front_right", "leg_rear_left", "leg_rear_right")
    legs = {n: ends[i] * [1, 0, 1] for n, i in zip(names, legs_idx, strict=True)}
    if rng.random() < 0.5:
        arm_h = rng.uniform(0.18, 0.25)
        for sgn in (-1, 1):
            x = sgn * (p["seat_width_front"] / 2 + 0.02)
            m.tube([x, seat_h - thick, -0.02], [x, seat_h + arm_h, -0.02], 0.015, "metal", square=True)
            m.box([x - 0.03, seat_h + arm_h, -0.17], [x + 0.03, seat_h + arm_h + 0.03, 0.12], "frame")
    kp = {**seat, **back, **legs}
    return m, kp


_CHAIR_BUILDERS = {
    "four_leg_open": _chair_four_leg,
    "four_leg_solid": _chair_four_leg,
    "armchair": _chair_four_leg,
    "stacking": _chair_stacking,
    "shell": _chair_shell,
    "stool_back": _chair_stool,
    "office": _chair_office,
}


# ---------------------------------------------------------------- tables and occluders
def _table(rng, style):
    m = _Mesh()
    if style == "dining":
        w, d, h = rng.uniform(1.1, 2.0), rng.uniform(0.8, 1.0), rng.uniform(0.72, 0.77)
        if rng.random() < 0.25:
            w = d = rng.uniform(0.8, 1.0)
    elif style == "desk":
        w, d, h = rng.uniform(1.1, 1.6), rng.uniform(0.6, 0.8), rng.uniform(0.71, 0.76)
    else:
        w, d, h = rng.uniform(0.8, 1.3), rng.uniform(0.45, 0.7), rng.uniform(0.38, 0.46)
    t = rng.uniform(0.025, 0.05)
    m.box([-w / 2, h - t, -d / 2], [w / 2, h, d / 2], "top")
    inset = rng.uniform(0.03, 0.09)
    r = rng.uniform(0.02, 0.035)
    x, z = w / 2 - inset, d / 2 - inset
    legs = {"leg_front_left": [-x, 0, -z], "leg_front_right": [x, 0, -z],
            "leg_rear_left": [-x, 0, z], "leg_rear_right": [x, 0, z]}
    panel = style == "desk" and rng.random() < 0.5
    if panel:  # desk on two side panels and a modesty panel at the rear
        pt = rng.uniform(0.02, 0.03)
        for sx in (-1, 1):
            m.box([sx * x - pt / 2, 0, -z], [sx * x + pt / 2, h - t, z], "frame")
        m.box([-x, rng.uniform(0.2, 0.4), z - 0.02], [x, h - t, z], "frame")
    else:
        metal = rng.random() < 0.4
        for q in legs.values():
            m.tube(q, np.array(q) + [0, h - t, 0], r * (0.7 if metal else 1), "metal" if metal else "frame",
                   square=not metal)
        apron = rng.uniform(0.05, 0.1)
        if style != "coffee" and rng.random() < 0.6:
            for (a, b) in (("leg_front_left", "leg_front_right"), ("leg_rear_left", "leg_rear_right"),
                           ("leg_front_left", "leg_rear_left"), ("leg_front_right", "leg_rear_right")):
                lo = np.minimum(legs[a], legs[b]) + [0, h - t - apron, 0]
                hi = np.maximum(legs[a], legs[b]) + [0, h - t, 0]
                m.box(lo - [0.01, 0, 0.01], hi + [0.01, 0, 0.01], "frame")
        if style == "coffee" and rng.random() < 0.5:
            m.box([-x, 0.1, -z], [x, 0.12, z], "top")
    kp = {"top_front_left": [-w / 2, h, -d / 2], "top_front_right": [w / 2, h, -d / 2],
          "top_rear_left": [-w / 2, h, d / 2], "top_rear_right": [w / 2, h, d / 2], **legs}
    return m, {k: np.asarray(v, float) for k, v in kp.items()}, {"width": w, "depth": d, "height": h}


def _sofa(rng, style):
    m = _Mesh()
    n = 2 if style == "two_seat" else 3
    w = n * rng.uniform(0.55, 0.7) + 0.3
    d, h_seat, h_back = rng.uniform(0.8, 0.95), rng.uniform(0.38, 0.46), rng.uniform(0.75, 0.95)
    arm = rng.uniform(0.12, 0.2)
    foot = 0.06
    m.box([-w / 2, foot, -d / 2], [w / 2, h_seat, d / 2], "fabric")
    m.box([-w / 2, foot, d / 2 - 0.2], [w / 2, h_back, d / 2], "fabric")
    for sx in (-1, 1):
        m.box([sx * w / 2 - (arm if sx > 0 else 0), foot, -d / 2],
              [sx * w / 2 + (arm if sx < 0 else 0), h_seat + 0.2, d / 2], "fabric")
    for sx, sz in itertools.product((-1, 1), (-1, 1)):
        c = np.array([sx * (w / 2 - 0.05), 0, sz * (d / 2 - 0.05)])
        m.box(c - [0.025, 0, 0.025], c + [0.025, foot, 0.025], "frame")
    return m, {}, {"seats": n}


def _plant(rng, style):
    m = _Mesh()
    pr, ph = rng.uniform(0.12, 0.22), rng.uniform(0.25, 0.5)
    m.tube([0, 0, 0], [0, ph, 0], pr, "pot", n=10)
    H = rng.uniform(0.6, 1.5)
    m.tube([0, ph, 0], [0, ph + H * 0.6, 0], 0.015, "frame", n=5)
    for _ in range(int(rng.integers(2, 5))):
        c = np.array([rng.uniform(-0.15, 0.15), ph + H * rng.uniform(0.45, 0.85), rng.uniform(-0.15, 0.15)])
        m.blob(c, rng.uniform(0.15, 0.3) * np.array([1, 1.2, 1]), "leaf", rng)
    return m, {}, {}


def _partition(rng, style):
    m = _Mesh()
    w, h, t = rng.uniform(0.8, 1.8), rng.uniform(1.0, 1.8), rng.uniform(0.03, 0.06)
    m.box([-w / 2, 0.02, -t / 2], [w / 2, h, t / 2], "fabric")
    for sx in (-1, 1):
        m.box([sx * w / 2 - 0.03, 0, -0.2], [sx * w / 2 + 0.03, 0.03, 0.2], "metal")
    return m, {}, {}


# ---------------------------------------------------------------- public API
def _build(cls: str, style: str, seed: int) -> ObjectModel:
    rng = np.random.default_rng([seed, CLASSES.index(cls), STYLES[cls].index(style)])
    if cls == "chair":
        params = _sample_proportions(rng)
        m, kp = _CHAIR_BUILDERS[style](rng, params, style)
    elif cls == "table":
        m, kp, params = _table(rng, style)
    elif cls == "sofa":
        m, kp, params = _sofa(rng, style)
    elif cls == "plant":
        m, kp, params = _plant(rng, style)
    elif cls == "clutter":
        m, kp, params = _distractors.build_clutter(rng, style)
    else:
        m, kp, params = _partition(rng, style)
    V, F, P, prim = m.build()
    # Slanted legs' bottom rings dip a few mm below the floor: cut them at the floor.
    V[:, 1] = np.maximum(V[:, 1], 0.0)
    prim[:, 1] = np.maximum(prim[:, 1], 0.0)
    names = KEYPOINTS[cls]
    K = np.array([kp[n] for n in names], float).reshape(len(names), 3)
    lo, hi = V.min(0), V.max(0)
    shift = np.array([(lo[0] + hi[0]) / 2, 0.0, (lo[2] + hi[2]) / 2])
    V = V - shift
    K = K - shift
    dims = tuple(float(v) for v in (hi - lo))
    coll = _collision_boxes(cls, V, prim - np.tile(shift, 2), K)
    if lo[1] < -1e-9:
        raise AssertionError(f"{cls}/{style}/{seed}: mesh below the floor ({lo[1]})")
    for a in (V, F, P, K, coll):
        a.setflags(write=False)
    return ObjectModel(cls=cls, style=style, model_id=f"{cls}/{style}/{seed}", vertices=V, faces=F,
                       parts=P, keypoints=K, keypoint_names=names, dims=dims,
                       params={k: float(v) for k, v in params.items()}, collision=coll)


def _band_boxes(V: np.ndarray, cuts: list[float]) -> np.ndarray:
    """AABBs of the vertices in horizontal bands, each spanning its whole band in y."""
    edges = [0.0, *cuts, float(V[:, 1].max())]
    out = []
    for y0, y1 in zip(edges[:-1], edges[1:], strict=True):
        sel = (V[:, 1] >= y0 - 1e-9) & (V[:, 1] <= y1 + 1e-9)
        if sel.sum() == 0 or y1 <= y0:
            continue
        lo, hi = V[sel].min(0), V[sel].max(0)
        out.append([lo[0], y0, lo[2], hi[0], y1, hi[2]])
    return np.array(out)


def _collision_boxes(cls: str, V: np.ndarray, prim: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Coarse object-frame boxes ``[B, 6]`` (lo xyz, hi xyz) used to keep objects apart."""
    if cls == "chair":
        # Bands: base (legs, spokes), seat, and above the seat (back, arms). The upper band
        # starts a little above the seat so a chair's seat slides under a table top while its
        # back or arms stop at the table's edge.
        seat_top = float(K[2:6, 1].max()) + 0.03
        return _band_boxes(V, [0.13, seat_top])
    if cls in ("table", "sofa"):
        return prim.copy()
    if cls == "plant":
        return np.array([prim[0], np.concatenate([prim[1:, :3].min(0), prim[1:, 3:].max(0)])])
    return np.concatenate([V.min(0), V.max(0)])[None]


def _check_cls_style(cls: str, style: str | None) -> None:
    if cls not in STYLES:
        raise ValueError(f"unknown object class {cls!r}; known: {list(STYLES)}")
    if style is not None and style not in STYLES[cls]:
        raise ValueError(f"unknown {cls} style {style!r}; known: {list(STYLES[cls])}")


@functools.lru_cache(maxsize=4096)
def _cached(cls: str, style: str, seed: int) -> ObjectModel:
    return _build(cls, style, seed)


def generate_model(cls: str, rng: np.random.Generator | int | None = None,
                   style: str | None = None) -> ObjectModel:
    """Generate one model of class ``cls``.

    Parameters
    ----------
    cls : str
        One of :data:`CLASSES`.
    rng : numpy Generator or int
        Source of the model's seed (a model is then rebuilt from its id alone).
    style : str, optional
        One of ``STYLES[cls]``; drawn uniformly when omitted.

    Examples
    --------
    >>> m = generate_model("chair", 0, style="office")
    >>> m.keypoints.shape, m.model_id == model_from_id(m.model_id).model_id
    ((10, 3), True)
    """
    _check_cls_style(cls, style)
    rng = np.random.default_rng(rng)
    if style is None:
        style = STYLES[cls][int(rng.integers(len(STYLES[cls])))]
    seed = int(rng.integers(2**31 - 1))
    return _cached(cls, style, seed)


def model_from_id(model_id: str) -> ObjectModel:
    """Rebuild a model from ``"{cls}/{style}/{seed}"``.

    Raises
    ------
    ValueError
        For an id that does not parse or names an unknown class or style.
    """
    parts = str(model_id).split("/")
    if len(parts) != 3 or not parts[2].isdigit():
        raise ValueError(f"model id {model_id!r}: expected 'class/style/seed'")
    cls, style, seed = parts
    _check_cls_style(cls, style)
    return _cached(cls, style, int(seed))


def model_database(cls: str, n: int, seed: int = 0,
                   styles: tuple[str, ...] | None = None) -> list[ObjectModel]:
    """``n`` models of a class, styles cycled evenly (deterministic in ``seed``)."""
    styles = tuple(styles or STYLES[cls])
    for s in styles:
        _check_cls_style(cls, s)
    rng = np.random.default_rng(seed)
    return [generate_model(cls, rng, styles[i % len(styles)]) for i in range(n)]
