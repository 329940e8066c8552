"""The renderer's appearance: materials, procedural textures, lighting looks, camera effects.

:class:`_Look` draws everything random about an image's appearance (floor, walls, light,
blur, noise, JPEG); ``_materials`` draws each model's part colours and material kinds;
the texture functions shade floor and walls; ``_postprocess`` adds the camera's blur, sensor
noise and JPEG artefacts. Used by :func:`seethrough_pgm.synth.render.render_scene` (which
re-exports these names) and by :mod:`seethrough_pgm.synth.looks`.
"""

from __future__ import annotations

import functools
import io
import math
import zlib
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageFilter
from scipy.ndimage import gaussian_filter

from seethrough_pgm.objects.models import PART_NAMES, ObjectModel

_PALETTES = {
    "wood": np.array([[0.55, 0.36, 0.2], [0.4, 0.25, 0.13], [0.7, 0.52, 0.33], [0.3, 0.18, 0.1],
                      [0.78, 0.63, 0.45], [0.2, 0.14, 0.1]]),
    "metal": np.array([[0.12, 0.12, 0.13], [0.6, 0.6, 0.62], [0.8, 0.8, 0.82], [0.35, 0.35, 0.37],
                       [0.9, 0.9, 0.88]]),
    "fabric": np.array([[0.55, 0.1, 0.1], [0.15, 0.25, 0.5], [0.3, 0.45, 0.3], [0.6, 0.58, 0.5],
                        [0.2, 0.2, 0.22], [0.75, 0.7, 0.6], [0.45, 0.3, 0.45], [0.8, 0.5, 0.2]]),
    "plastic": np.array([[0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.85, 0.2, 0.15], [0.2, 0.5, 0.8],
                         [0.95, 0.75, 0.1], [0.3, 0.7, 0.5], [0.9, 0.5, 0.6]]),
    "leaf": np.array([[0.15, 0.4, 0.12], [0.25, 0.5, 0.18], [0.1, 0.3, 0.15]]),
    "pot": np.array([[0.65, 0.35, 0.22], [0.9, 0.9, 0.88], [0.3, 0.3, 0.32]]),
}
# Which palettes each part slot draws from.
_PART_PALETTES = {
    "frame": ("wood", "metal"), "seat": ("wood", "plastic", "fabric"),
    "back": ("wood", "plastic", "fabric"), "metal": ("metal",), "fabric": ("fabric",),
    "pot": ("pot",), "leaf": ("leaf",), "top": ("wood", "plastic", "metal"),
}
_KIND_ID = {k: i for i, k in enumerate(_PALETTES)}


def _materials(models: list[ObjectModel], seed: int):
    """Per object and part: colour [N, P, 3] and material kind [N, P].

    Drawn per model id from ``(seed, crc32(model_id))``: objects sharing a model share its
    materials, and an object's look does not depend on which other objects are in the scene.
    """
    P = len(PART_NAMES)
    cols = np.zeros((len(models), P, 3))
    kinds = np.zeros((len(models), P), np.int64)
    by_model: dict[str, tuple] = {}
    for i, m in enumerate(models):
        if m.model_id not in by_model:
            rng = np.random.default_rng([seed, zlib.crc32(m.model_id.encode())])
            cc = np.zeros((P, 3))
            kk = np.zeros(P, np.int64)
            for p, name in enumerate(PART_NAMES):
                opts = _PART_PALETTES[name]
                kind = opts[int(rng.integers(len(opts)))]
                pal = _PALETTES[kind]
                base = pal[int(rng.integers(len(pal)))]
                cc[p] = np.clip(base * rng.uniform(0.8, 1.2) + rng.normal(0, 0.04, 3), 0.02, 1)
                kk[p] = _KIND_ID[kind]
            # Seat and back usually share a material.
            if rng.random() < 0.7:
                cc[PART_NAMES.index("back")] = cc[PART_NAMES.index("seat")]
                kk[PART_NAMES.index("back")] = kk[PART_NAMES.index("seat")]
            by_model[m.model_id] = (cc, kk)
        cols[i], kinds[i] = by_model[m.model_id]
    return cols, kinds


_NOISE_N = 256


@functools.lru_cache(maxsize=1)
def _noise_texture() -> np.ndarray:
    """A fixed, tileable, smooth noise texture in [0, 1] (float32 [256, 256])."""
    t = gaussian_filter(np.random.default_rng(1234).random((_NOISE_N, _NOISE_N)), 3.0, mode="wrap")
    t = (t - t.min()) / (t.max() - t.min())
    return t.astype(np.float32)


def _value_noise2(x: np.ndarray, y: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """Smooth 2D noise in [0, 1] with features about ``1 / scale`` apart (texture lookup)."""
    tex = _noise_texture()
    ox, oy = (seed * 37) % _NOISE_N, (seed * 91) % _NOISE_N
    i = (np.asarray(x * (scale * 8), np.float32).astype(np.int64) + ox) % _NOISE_N
    j = (np.asarray(y * (scale * 8), np.float32).astype(np.int64) + oy) % _NOISE_N
    return tex[i, j]


def _hash2(a: np.ndarray, b: np.ndarray | int, seed: int) -> np.ndarray:
    """Pseudo-random values in [0, 1) from integer lattice cells (a, b)."""
    h = (np.asarray(a, np.int64) * 73856093) ^ (np.asarray(b, np.int64) * 19349663) ^ (seed * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float32) * np.float32(1 / 65536.0)


@dataclass(frozen=True)
class _Look:
    """Everything random about an image's appearance."""

    floor_kind: str
    floor_col: np.ndarray
    floor_col2: np.ndarray
    floor_scale: float
    floor_angle: float
    wall_col: np.ndarray
    base_col: np.ndarray
    base_h: float
    wall_kind: str
    ceil_col: np.ndarray
    light_dir: np.ndarray
    light_col: np.ndarray
    ambient: float
    diffuse: float
    gamma: float
    noise: float
    blur: float
    jpeg: int | None
    seed: int
    shadow: float
    vignette: float
    #: Wall decals (windows, doors, posters): rows of (wall 0-3, centre fraction along the
    #: wall, width m, bottom m, top m, r, g, b, kind 0 window / 1 door / 2 poster).
    decals: np.ndarray = field(default_factory=lambda: np.zeros((0, 9)))

    @staticmethod
    def sample(rng: np.random.Generator, randomize: bool = True) -> _Look:
        if not randomize:
            return _Look("wood", np.array([0.55, 0.4, 0.28]), np.array([0.45, 0.32, 0.22]), 0.15,
                         0.0, np.array([0.85, 0.83, 0.78]), np.array([0.4, 0.35, 0.3]), 0.1,
                         "paint", np.array([0.92, 0.92, 0.9]), _unit([0.4, 1.0, -0.5]),
                         np.ones(3), 0.45, 0.6, 1.0, 0.0, 0.0, None, 0, 0.35, 0.0)
        kind = str(rng.choice(["wood", "tiles", "carpet", "concrete"], p=[0.4, 0.25, 0.2, 0.15]))
        base = {"wood": [0.55, 0.38, 0.24], "tiles": [0.75, 0.73, 0.7], "carpet": [0.45, 0.42, 0.4],
                "concrete": [0.6, 0.6, 0.58]}[kind]
        fc = np.clip(np.array(base) * rng.uniform(0.6, 1.3) + rng.normal(0, 0.08, 3), 0.05, 0.95)
        fc2 = np.clip(fc * rng.uniform(0.7, 1.1) + rng.normal(0, 0.05, 3), 0.02, 0.98)
        wc = np.clip(rng.uniform(0.45, 0.95) + rng.normal(0, 0.07, 3), 0.1, 1.0)
        el = math.radians(rng.uniform(25, 80))
        az = rng.uniform(-math.pi, math.pi)
        light = np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
        return _Look(
            floor_kind=kind, floor_col=fc, floor_col2=fc2,
            floor_scale={"wood": rng.uniform(0.09, 0.22), "tiles": rng.uniform(0.3, 0.7),
                         "carpet": 1.0, "concrete": 1.0}[kind],
            floor_angle=float(rng.integers(2)) * math.pi / 2,
            wall_col=wc, base_col=np.clip(wc * rng.uniform(0.3, 1.2), 0.02, 1),
            base_h=float(rng.uniform(0.0, 0.15)) if rng.random() < 0.7 else 0.0,
            wall_kind=str(rng.choice(["paint", "stripes", "panels"], p=[0.6, 0.2, 0.2])),
            ceil_col=np.clip(rng.uniform(0.8, 1.0) + rng.normal(0, 0.03, 3), 0, 1),
            light_dir=light, light_col=np.clip(1 + rng.normal(0, 0.06, 3), 0.8, 1.2),
            ambient=float(rng.uniform(0.3, 0.6)), diffuse=float(rng.uniform(0.35, 0.75)),
            gamma=float(rng.uniform(0.8, 1.25)),
            noise=float(rng.uniform(0, 0.035)) if rng.random() < 0.8 else 0.0,
            blur=float(rng.uniform(0.3, 1.2)) if rng.random() < 0.5 else 0.0,
            jpeg=int(rng.integers(40, 96)) if rng.random() < 0.7 else None,
            seed=int(rng.integers(1 << 20)), shadow=float(rng.uniform(0.2, 0.5)),
            vignette=float(rng.uniform(0, 0.3)),
            decals=_sample_decals(rng),
        )


def _sample_decals(rng: np.random.Generator) -> np.ndarray:
    rows = []
    for _ in range(int(rng.integers(0, 7))):
        kind = int(rng.choice(3, p=[0.35, 0.2, 0.45]))
        if kind == 0:  # window: bright, sill at 0.8-1.0 m
            w, y0, y1 = rng.uniform(0.6, 1.6), rng.uniform(0.8, 1.0), rng.uniform(1.9, 2.4)
            col = np.clip(rng.uniform(0.8, 1.0) + rng.normal(0, 0.05, 3) + [0, 0.02, 0.06], 0, 1)
        elif kind == 1:  # door: from the floor
            w, y0, y1 = rng.uniform(0.8, 1.0), 0.0, rng.uniform(2.0, 2.2)
            col = np.clip(rng.uniform(0.2, 0.8) * np.array([1.0, 0.85, 0.7]) + rng.normal(0, 0.05, 3), 0, 1)
        else:  # poster or picture
            w = rng.uniform(0.3, 1.0)
            y0 = rng.uniform(1.0, 1.5)
            y1 = y0 + w * rng.uniform(0.6, 1.4)
            col = rng.uniform(0.05, 0.95, 3)
        rows.append([rng.integers(4), rng.uniform(0.1, 0.9), w, y0, y1, *col, kind])
    return np.array(rows, float).reshape(-1, 9)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _floor_texture(x: np.ndarray, z: np.ndarray, look: _Look) -> np.ndarray:
    c, s = math.cos(look.floor_angle), math.sin(look.floor_angle)
    a, b = c * x + s * z, -s * x + c * z
    sd = look.seed
    if look.floor_kind == "wood":
        w = look.floor_scale
        plank = np.floor(a / w)
        length = 1.2
        shift = _hash2(plank, 0, sd) * length
        seg = np.floor((b + shift) / length)
        tone = _hash2(plank, seg, sd + 1)
        grain = 0.5 + 0.5 * np.sin(b * 40 + 6 * _value_noise2(a, b, 3.0, sd))
        fa, fb = a / w - plank, (b + shift) / length - seg
        seam = (np.minimum(fa, 1 - fa) * w < 0.004) | (np.minimum(fb, 1 - fb) * length < 0.004)
        t = (0.35 + 0.4 * tone + 0.25 * grain)[..., None]
        col = look.floor_col * t + look.floor_col2 * (1 - t)
        col = np.where(seam[..., None], col * 0.55, col)
    elif look.floor_kind == "tiles":
        w = look.floor_scale
        ta, tb = np.floor(a / w), np.floor(b / w)
        fa, fb = a / w - ta, b / w - tb
        grout = (np.minimum(fa, 1 - fa) * w < 0.006) | (np.minimum(fb, 1 - fb) * w < 0.006)
        checker = ((ta + tb) % 2 == 0)[..., None] if (sd % 3 == 0) else np.zeros(a.shape + (1,), bool)
        tone = _hash2(ta, tb, sd)[..., None]
        col = np.where(checker, look.floor_col2, look.floor_col) * (0.93 + 0.1 * tone)
        col = np.where(grout[..., None], col * 0.6 + 0.15, col)
    elif look.floor_kind == "carpet":
        n = 0.6 * _value_noise2(a, b, 2.0, sd) + 0.4 * _value_noise2(a, b, 40.0, sd + 3)
        col = look.floor_col * (0.8 + 0.35 * n)[..., None]
    else:
        n = 0.7 * _value_noise2(a, b, 0.8, sd) + 0.3 * _value_noise2(a, b, 9.0, sd + 5)
        col = look.floor_col * (0.75 + 0.4 * n)[..., None]
    return col


def _wall_texture(u: np.ndarray, y: np.ndarray, look: _Look, wall: np.ndarray | None = None,
                  extent: np.ndarray | None = None) -> np.ndarray:
    """Wall colour at (u along the wall, height y); ``wall`` ids 0-3 (x_min, x_max, z_min, z_max)
    and ``extent`` [4, 2] (u range of each wall) place the decals."""
    col = np.broadcast_to(look.wall_col.astype(np.float32), u.shape + (3,)).copy()
    n = _value_noise2(u, y, 1.5, look.seed + 11)
    col *= (0.92 + 0.12 * n)[..., None]
    if look.wall_kind == "stripes":
        st = (np.floor(u / 0.12) % 2 == 0)[..., None]
        col = np.where(st, col * 0.88, col)
    elif look.wall_kind == "panels":
        fu = (u / 0.9) % 1.0
        edge = ((fu < 0.01) | (fu > 0.99)) & (y < 1.0)
        col = np.where(edge[..., None], col * 0.7, col)
        col = np.where(((y > 0.98) & (y < 1.02))[..., None], col * 0.75, col)
    if look.base_h > 0:
        col = np.where((y < look.base_h)[..., None], look.base_col, col)
    if wall is not None and extent is not None:
        for wi, frac, w, y0, y1, r, g, b, kind in look.decals:
            lo, hi = extent[int(wi)]
            c = lo + frac * (hi - lo)
            sel = np.nonzero((wall == wi) & (np.abs(u - c) < w / 2) & (y >= y0) & (y <= y1))[0]
            if len(sel) == 0:
                continue
            du, dy = np.abs(u[sel] - c), y[sel]
            frame = (du > w / 2 - 0.05) | (dy < y0 + 0.05) | (dy > y1 - 0.05)
            dc = np.array([r, g, b], np.float32)
            if kind == 0:  # window panes with a cross bar
                frame |= (du < 0.025) | (np.abs(dy - (y0 + y1) / 2) < 0.025)
                val = np.where(frame[:, None], 0.9, dc * (0.9 + 0.2 * _value_noise2(u[sel], dy, 2.0, 5)[:, None]))
            elif kind == 1:
                val = np.where(frame[:, None], dc * 0.7, dc)
            else:
                pat = _value_noise2(u[sel] * 3, dy * 3, 1.0, int(frac * 1000))[:, None]
                val = np.where(frame[:, None], 0.1, dc * (0.5 + pat))
            col[sel] = val
    return col


@functools.lru_cache(maxsize=4)
def _noise_field(H: int, W: int) -> np.ndarray:
    """A fixed standard-normal field [2H, 2W, 3] (float32) that images crop their noise from."""
    return np.random.default_rng(4321).standard_normal((2 * H, 2 * W, 3), dtype=np.float32)


def _postprocess(image: np.ndarray, look: _Look, rng: np.random.Generator) -> np.ndarray:
    """Blur, sensor noise and JPEG artefacts on an 8-bit image, as a camera would."""
    im = Image.fromarray(image)
    if look.blur > 0:
        im = im.filter(ImageFilter.GaussianBlur(radius=look.blur))
    if look.noise > 0:
        H, W = image.shape[:2]
        field_ = _noise_field(H, W)
        # A random crop of a fixed Gaussian field: per-image noise without drawing 3HW normals.
        oy, ox = int(rng.integers(H + 1)), int(rng.integers(W + 1))
        n = field_[oy:oy + H, ox:ox + W]
        a = np.asarray(im, np.float32) + n * np.float32(255 * look.noise)
        im = Image.fromarray((np.clip(a, 0, 255) + 0.5).astype(np.uint8))
    if look.jpeg is not None:
        buf = io.BytesIO()
        im.save(buf, format="JPEG", quality=look.jpeg)
        buf.seek(0)
        im = Image.open(buf).convert("RGB")
    return np.asarray(im, np.uint8)
