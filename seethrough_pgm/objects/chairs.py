"""Procedural chairs: proportions drawn from KeypointNet's statistics, one builder per style.

:func:`chair_proportions` reads the calibrated Gaussian (``seethrough_pgm/data/chair_proportions.json``,
made by ``seethrough_pgm.synth.calibrate``); each builder of :data:`_CHAIR_BUILDERS` takes the
model's generator, the sampled proportions and the style and returns the mesh and the 10
standard keypoints (:data:`seethrough_pgm.objects.models.CHAIR_KEYPOINTS`) by name.
"""

from __future__ import annotations

import functools
import itertools
import json
import math

import numpy as np

from seethrough_pgm.objects.mesh import _Mesh
from seethrough_pgm.paths import DATA_DIR

__all__ = ["chair_proportions"]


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
