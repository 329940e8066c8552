"""Generator ``synth-2``: renders that look more like photos (domain randomisation v2).

``synth-1`` (:func:`seethrough_pgm.synth.render.sample_image`) stays as it is, byte for byte:
its test split is the benchmark. ``synth-2`` (:func:`sample_image_v2`) draws the same kind of
scene and camera, then:

- **scene**: adds 2-8 pieces of clutter (:mod:`seethrough_pgm.synth.distractors`: cabinets,
  wardrobes, shelves with books, sideboards, beds, radiators, boxes, bags, floor lamps, bins);
  about 12 % of images become **chair-free rooms** (chairs removed, clutter and tables kept),
  hard negatives;
- **camera**: a random crop and scale (30 %: zoom 1-1.6 about a random point), done on the
  intrinsics, so the annotation stays exact;
- **materials and textures**: floors, walls and ceilings get world-anchored texture detail
  (perspective-correct, from the depth map) from scikit-image's shipped photographs (brick,
  gravel, grass, and crops of the colour photos) or fractal value noise; framed pictures from
  those photos on the walls; every object gets a per-object colour shift, and a texture of its
  own (grain, weave or a photo crop), chairs included;
- **light**: colour temperature (2700-6500 K, 10-45 % of its cast left after the camera's white
  balance), intensity, a point light's falloff over the room
  and soft shadows of the objects' boxes cast by it onto floor and walls (a ray-box test per
  pixel, blurred);
- **camera effects**: auto exposure (the mean brought to 0.38-0.6), colour jitter (saturation
  0.2-1.0, white balance, contrast, gamma), vignetting,
  defocus or motion blur, resolution loss, chromatic aberration, shot and read noise, JPEG at
  quality 30-95.

Deterministic in the seed (same seed, same bytes); every random draw comes from streams of
``numpy.random.default_rng([seed, k])`` with ``k`` >= 2 (``synth-1`` uses ``k = 1``).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math

import numpy as np
from PIL import Image, ImageDraw, ImageFilter
from scipy.ndimage import convolve, gaussian_filter
from skimage import data as skdata

from seethrough_pgm.synth.appearance import _value_noise2
from seethrough_pgm.synth.distractors import add_clutter
from seethrough_pgm.synth.render import (
    RenderResult,
    _drop_out_of_view,
    draw_keypoints,
    render_scene,
    sample_image,
    sample_view,
)
from seethrough_pgm.synth.scenes import ModelPool
from seethrough_pgm.synth.seeds import image_seed
from seethrough_pgm.world.schema import Annotation, Scene

__all__ = ["GENERATOR", "GENERATORS", "sample_image_v2", "restyle", "texture_sources",
           "P_CHAIR_FREE", "sampler", "contact_sheet"]

GENERATOR = "synth-2"
#: Every generator version a dataset may be written with.
GENERATORS: tuple[str, ...] = ("synth-1", "synth-2")
#: Share of synth-2 images with every chair removed (hard negatives).
P_CHAIR_FREE = 0.12
P_CROP = 0.3


def sampler(generator: str):
    """The ``sample_image``-like function of a generator version."""
    if generator == "synth-1":
        return sample_image
    if generator == "synth-2":
        return sample_image_v2
    raise ValueError(f"unknown generator {generator!r}; known: {', '.join(GENERATORS)}")


# ------------------------------------------------------------------ texture sources
@functools.lru_cache(maxsize=1)
def texture_sources() -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """``(grey textures, colour photos)`` shipped with scikit-image (no download), float32.

    Grey ones (brick, gravel, grass, the moon's surface) are high-pass detail in [-1, 1] (zero mean,
    unit-ish spread); colour ones are RGB in [0, 1] (pictures, object textures).
    """
    grey = []
    for name in ("brick", "gravel", "grass", "moon"):
        try:
            g = np.asarray(getattr(skdata, name)(), np.float32)
        except Exception:  # noqa: BLE001 - an image that needs a download is skipped
            continue
        if g.ndim == 3:
            g = g[..., :3].mean(-1)
        g = (g - g.mean()) / (g.std() + 1e-6)
        grey.append(np.clip(g / 2.5, -1, 1).astype(np.float32))
    colour = []
    for name in ("coffee", "chelsea", "astronaut", "rocket", "motorcycle_left", "hubble_deep_field",
                 "immunohistochemistry", "retina", "color"):
        try:
            c = np.asarray(getattr(skdata, name)())
        except Exception:  # noqa: BLE001
            continue
        if c.ndim == 3 and c.shape[2] >= 3:
            colour.append(c[..., :3].astype(np.float32) / 255.0)
    return tuple(grey), tuple(colour)


def _fractal(x: np.ndarray, y: np.ndarray, scale: float, seed: int, octaves: int = 3) -> np.ndarray:
    """Fractal value noise in about [-1, 1] at world coordinates (metres)."""
    out = np.zeros(x.shape, np.float32)
    amp, tot = 1.0, 0.0
    for o in range(octaves):
        out += amp * (_value_noise2(x, y, scale * 2 ** o, seed + 17 * o) - 0.5)
        tot += amp
        amp *= 0.5
    return out * (2.0 / tot) * 1.7


def _lookup(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Mirror-tiled nearest lookup of ``tex`` at texel coordinates (u along x, v along y)."""
    h, w = tex.shape[:2]
    iu = np.floor(u).astype(np.int64) % (2 * w)
    iv = np.floor(v).astype(np.int64) % (2 * h)
    iu = np.where(iu >= w, 2 * w - 1 - iu, iu)
    iv = np.where(iv >= h, 2 * h - 1 - iv, iv)
    return tex[iv, iu]


# ------------------------------------------------------------------ the generator
def _crop_camera(cam, rng: np.random.Generator):
    """A random zoom (1-1.6) about a random point: new intrinsics, same size."""
    z = float(rng.uniform(1.0, 1.6))
    W, H = cam.width, cam.height
    K = np.array(cam.K, float)
    # the new image shows the window [x0, x0 + W/z] x [y0, y0 + H/z] of the old one
    x0 = float(rng.uniform(0, W - W / z))
    y0 = float(rng.uniform(0, H - H / z))
    K2 = K.copy()
    K2[0, 0] *= z
    K2[1, 1] *= z
    K2[0, 1] *= z
    K2[0, 2] = (K[0, 2] + 0.5 - x0) * z - 0.5
    K2[1, 2] = (K[1, 2] + 0.5 - y0) * z - 0.5
    return dataclasses.replace(cam, K=K2)


def sample_image_v2(seed: int, size: tuple[int, int] = (320, 240), families=None,
                    family: str | None = None, pool=None, randomize: bool = True):
    """One random annotated ``synth-2`` image (deterministic in ``seed``).

    The same arguments as :func:`~seethrough_pgm.synth.render.sample_image`; returns a
    :class:`~seethrough_pgm.synth.render.RenderResult` whose annotation's extras record
    ``generator: "synth-2"``, whether the room was made chair-free and the crop zoom.
    ``randomize=False`` gives the plain look of synth-1's ``randomize=False`` on the synth-2
    scene (clutter, crop and chair-free rooms still apply).
    """
    rng = np.random.default_rng([int(seed), 2])
    scene, cam = sample_view(rng, size, families=families, family=family, pool=pool)
    chair_free = bool(rng.random() < P_CHAIR_FREE)
    objs = scene.objects
    if chair_free:
        objs = tuple(o for o in objs if o.cls != "chair")
    scene = Scene(objs, scene.room, scene.layout, int(seed))
    scene = add_clutter(scene, cam, rng)
    zoom = 1.0
    if rng.random() < P_CROP:
        cam2 = _crop_camera(cam, rng)
        zoom = float(cam2.K[0, 0] / cam.K[0, 0])
        cam = cam2
    res = render_scene(scene, cam, rng=int(seed), randomize=randomize, postprocess=False)
    res = _drop_out_of_view(res)
    image = restyle(res, np.random.default_rng([int(seed), 3])) if randomize else res.image
    a = res.annotation
    ann = Annotation(a.scene, a.camera, a.objects, a.image, int(seed),
                     {**a.extras, "render_seed": int(seed), "randomize": bool(randomize),
                      "generator": GENERATOR, "chair_free": chair_free, "zoom": round(zoom, 6)})
    return RenderResult(image, res.depth, res.instance, res.surface, ann, res.timings)


# ------------------------------------------------------------------ restyling
def _kelvin_rgb(k: float) -> np.ndarray:
    """Approximate white-balanced tint of a black body at ``k`` kelvin (6500 K -> ~1, 1, 1)."""
    t = k / 100.0
    r = 1.0 if t <= 66 else min(1.0, 1.2929 * (t - 60) ** -0.1332)
    g = (0.3901 * math.log(t) - 0.6318) if t <= 66 else 1.1299 * (t - 60) ** -0.0755
    b = 1.0 if t >= 66 else (0.0 if t <= 19 else 0.5432 * math.log(t - 10) - 1.1963)
    c = np.clip(np.array([r, g, b]), 0.05, 1.0)
    return (c / c.mean()).astype(np.float32)


def _world_points(res) -> np.ndarray:
    cam = res.camera
    H, W = res.depth.shape
    jj, ii = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pix = np.stack([jj, ii, np.ones_like(jj)], -1).reshape(-1, 3)
    rays = pix @ (np.asarray(cam.R).T @ np.linalg.inv(cam.K)).T
    return (cam.center + rays * res.depth.reshape(-1, 1).astype(np.float64)).reshape(H, W, 3)


def _box_shadow(X: np.ndarray, sel: np.ndarray, light: np.ndarray, scene: Scene) -> np.ndarray:
    """1 where the segment from a surface point to the light passes through an object's box."""
    pts = X[sel]
    hit = np.zeros(len(pts), bool)
    d = light[None] - pts
    for o in scene.objects:
        w, h, dp = (np.asarray(o.dims) * o.pose.s)
        c, s = math.cos(o.pose.theta), math.sin(o.pose.theta)
        # world -> object frame (inverse of x' = c x + s z, z' = -s x + c z)
        px, pz = pts[:, 0] - o.pose.x, pts[:, 2] - o.pose.z
        ox, oz = c * px - s * pz, s * px + c * pz
        dx, dz = c * d[:, 0] - s * d[:, 2], s * d[:, 0] + c * d[:, 2]
        lo = np.array([-w / 2, 0.0, -dp / 2])
        hi = np.array([w / 2, h, dp / 2])
        o3 = np.stack([ox, pts[:, 1], oz], 1)
        d3 = np.stack([dx, d[:, 1], dz], 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - o3) / d3
            t2 = (hi - o3) / d3
        tmin = np.nanmax(np.minimum(t1, t2), 1)
        tmax = np.nanmin(np.maximum(t1, t2), 1)
        hit |= (tmax > np.maximum(tmin, 1e-3)) & (tmin < 1.0)
    out = np.zeros(sel.shape, np.float32)
    out[sel] = hit
    return out


def restyle(res, rng: np.random.Generator) -> np.ndarray:
    """The synth-2 look of a clean render (``postprocess=False``): uint8 ``[H, W, 3]``."""
    img = res.image.astype(np.float32) / 255.0
    H, W = img.shape[:2]
    surf = res.surface
    inst = res.instance
    X = _world_points(res)
    grey, colour = texture_sources()
    room = res.scene.room
    scene = res.scene
    seed = int(rng.integers(1 << 20))

    # -- room surfaces: world-anchored detail (metres -> texels)
    for code in (1, 2, 3):
        m = surf == code
        if not m.any():
            continue
        P = X[m]
        if code == 2 and room is not None:  # which wall: along-wall coordinate
            onx = np.minimum(np.abs(P[:, 0] - room.x_min), np.abs(P[:, 0] - room.x_max))
            onz = np.minimum(np.abs(P[:, 2] - room.z_min), np.abs(P[:, 2] - room.z_max))
            a = np.where(onx < onz, P[:, 2], P[:, 0])
            b = P[:, 1]
        else:
            a, b = P[:, 0], P[:, 2]
        r = rng.random()
        strength = float(rng.uniform(0.08, 0.35 if code != 3 else 0.12))
        if grey and r < 0.55:
            tex = grey[int(rng.integers(len(grey)))]
            metres = float(rng.uniform(0.6, 3.0))  # the texture's width on the surface
            k = tex.shape[1] / metres
            detail = _lookup(tex, (a - a.min()) * k + rng.uniform(0, 512), b * k + rng.uniform(0, 512))
        else:
            detail = _fractal(a, b, float(rng.uniform(0.5, 6.0)), seed + code)
        tint = np.clip(1 + rng.normal(0, 0.06, 3), 0.8, 1.2).astype(np.float32)
        img[m] = img[m] * tint * (1 + strength * detail[:, None])

    # -- framed pictures (photos) on the walls
    if colour and room is not None:
        for _ in range(int(rng.integers(0, 3))):
            _picture(img, X, surf, room, colour[int(rng.integers(len(colour)))], rng)

    # -- objects: colour shift and a texture of their own
    ids = np.unique(inst[inst > 0])
    for i in ids:
        m = inst == i
        o = scene.objects[int(i) - 1]
        P = X[m]
        shift = np.clip(1 + rng.normal(0, 0.1, 3), 0.7, 1.3).astype(np.float32)
        if rng.random() < 0.25:  # desaturate or re-hue strongly
            g = img[m].mean(1, keepdims=True)
            img[m] = g + (img[m] - g) * float(rng.uniform(0.0, 0.6))
        kind = rng.random()
        # object-frame coordinates so the texture moves with the object
        c, s = math.cos(o.pose.theta), math.sin(o.pose.theta)
        px, pz = P[:, 0] - o.pose.x, P[:, 2] - o.pose.z
        ox, oz = c * px - s * pz, s * px + c * pz
        if kind < 0.3:  # wood grain
            f = float(rng.uniform(20, 60))
            n = _fractal(ox, P[:, 1], 3.0, seed + int(i))
            detail = np.sin(f * (ox + oz) + 6 * n)
            st = float(rng.uniform(0.05, 0.18))
        elif kind < 0.55:  # weave / fabric
            f = float(rng.uniform(150, 400))
            detail = 0.5 * (np.sin(f * ox) + np.sin(f * P[:, 1])) + 0.5 * _fractal(ox, oz, 20.0, seed + int(i))
            st = float(rng.uniform(0.04, 0.14))
        elif kind < 0.75 and colour:  # a photo crop as the material (prints, patterned fabric)
            tex = colour[int(rng.integers(len(colour)))]
            k = tex.shape[1] / float(rng.uniform(0.3, 1.5))
            rgb = _lookup(tex, (ox + oz) * k + rng.uniform(0, 500), P[:, 1] * k + rng.uniform(0, 500))
            a_ = float(rng.uniform(0.15, 0.5))
            lum = img[m].mean(1, keepdims=True) / max(1e-3, float(img[m].mean()))
            img[m] = (1 - a_) * img[m] + a_ * rgb * lum * float(img[m].mean())
            detail, st = np.zeros(len(P), np.float32), 0.0
        else:  # smooth, with blotches
            detail = _fractal(ox, P[:, 1], float(rng.uniform(2, 10)), seed + int(i))
            st = float(rng.uniform(0.03, 0.12))
        img[m] = img[m] * shift * (1 + st * detail[:, None])

    # -- light: colour temperature, intensity, a point light's falloff and its soft shadows
    kelvin = float(rng.uniform(2700, 6500))
    # the camera's white balance takes most of the cast away: a residual of 10-45 % is left
    img = img * _kelvin_rgb(kelvin) ** float(rng.uniform(0.1, 0.45)) * float(rng.uniform(0.7, 1.25))
    if room is not None and rng.random() < 0.8:
        L = np.array([rng.uniform(room.x_min, room.x_max), room.height - 0.05,
                      rng.uniform(room.z_min, room.z_max)])
        dist2 = ((X - L) ** 2).sum(-1)
        r0 = float(rng.uniform(1.5, 4.0))
        fall = 1.0 / (1.0 + dist2 / r0 ** 2)
        amt = float(rng.uniform(0.2, 0.6))
        gain = (1 - amt) + amt * fall / max(1e-6, float(fall.mean()))  # mean brightness kept
        sel = (surf == 1) | (surf == 2)
        if len(scene.objects) and sel.any():
            sh = _box_shadow(X, sel, L, scene)
            sh = gaussian_filter(sh, float(rng.uniform(2.0, 6.0))) * sel
            gain = gain * (1 - float(rng.uniform(0.25, 0.55)) * sh)
        img = img * gain[..., None].astype(np.float32)
    return _camera_effects(np.clip(img, 0, 1), rng)


def _picture(img, X, surf, room, photo, rng) -> None:
    """Paste a framed crop of ``photo`` onto one wall (world-anchored, perspective-correct)."""
    wall = int(rng.integers(4))
    w = float(rng.uniform(0.4, 1.2))
    h = w * float(rng.uniform(0.6, 1.3))
    y0 = float(rng.uniform(1.0, 1.6))
    m = surf == 2
    P = X[m]
    if wall < 2:
        on = np.abs(P[:, 0] - (room.x_min if wall == 0 else room.x_max)) < 0.02
        a, span = P[:, 2], (room.z_min, room.z_max)
    else:
        on = np.abs(P[:, 2] - (room.z_min if wall == 2 else room.z_max)) < 0.02
        a, span = P[:, 0], (room.x_min, room.x_max)
    if span[1] - span[0] < w + 0.2:
        return
    c0 = float(rng.uniform(span[0] + 0.1, span[1] - 0.1 - w))
    u = (a - c0) / w
    v = 1 - (P[:, 1] - y0) / h
    frame = 0.04 / w
    inside = on & (u >= -frame) & (u <= 1 + frame) & (v >= -frame * w / h) & (v <= 1 + frame * w / h)
    if not inside.any():
        return
    ph, pw = photo.shape[:2]
    cw = int(rng.uniform(0.4, 1.0) * pw)
    ch = min(ph, int(cw * h / w))
    cx, cy = int(rng.integers(0, pw - cw + 1)), int(rng.integers(0, ph - ch + 1))
    pic = (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1) & inside
    vals = img[m]
    shade = vals.mean(1, keepdims=True) / max(1e-3, float(vals.mean()))
    fcol = np.array(rng.uniform(0.05, 0.9, 3), np.float32)
    vals[inside & ~pic] = fcol * shade[inside & ~pic]
    iu = np.clip((u[pic] * (cw - 1)).astype(int) + cx, 0, pw - 1)
    iv = np.clip((v[pic] * (ch - 1)).astype(int) + cy, 0, ph - 1)
    vals[pic] = photo[iv, iu] * np.clip(shade[pic] * 0.9, 0.3, 1.3)
    img[m] = vals


@functools.lru_cache(maxsize=4)
def _noise_field(H: int, W: int) -> np.ndarray:
    return np.random.default_rng(8765).standard_normal((2 * H, 2 * W, 3), dtype=np.float32)


def _camera_effects(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour jitter, vignette, blur, resolution loss, aberration, noise, JPEG."""
    H, W = img.shape[:2]
    g = img.mean(-1, keepdims=True)
    # saturation: real rooms under mixed light are duller than the renderer's palettes
    img = g + (img - g) * float(rng.uniform(0.2, 1.0))
    img = img * np.clip(1 + rng.normal(0, 0.06, 3), 0.85, 1.15).astype(np.float32)  # white balance
    # auto exposure, as a camera meters: the mean brought to a mid-grey target (highlights clip)
    lum = float(img.mean())
    img = img * float(np.clip(rng.uniform(0.38, 0.6) / max(lum, 1e-3), 0.5, 3.0))
    mu = float(img.mean())
    img = mu + (img - mu) * float(rng.uniform(0.8, 1.4))  # contrast
    if rng.random() < 0.6:
        jj, ii = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
        r2 = ((jj - W / 2) ** 2 + (ii - H / 2) ** 2) / np.float32((W / 2) ** 2 + (H / 2) ** 2)
        img = img * (1 - float(rng.uniform(0.1, 0.45)) * r2)[..., None]
    img = np.clip(img, 0, 1) ** float(rng.uniform(0.75, 1.3))
    im = Image.fromarray((img * 255 + 0.5).astype(np.uint8))
    r = rng.random()
    if r < 0.45:
        im = im.filter(ImageFilter.GaussianBlur(radius=float(rng.uniform(0.3, 1.4))))
    elif r < 0.55:  # motion blur: a short line kernel
        n = int(rng.integers(3, 7))
        k = np.zeros((n, n), np.float32)
        if rng.random() < 0.5:
            k[n // 2, :] = 1
        else:
            np.fill_diagonal(k, 1)
        a = np.asarray(im, np.float32)
        a = np.stack([convolve(a[..., c], k / k.sum(), mode="nearest") for c in range(3)], -1)
        im = Image.fromarray(np.clip(a + 0.5, 0, 255).astype(np.uint8))
    if rng.random() < 0.2:  # resolution loss
        f = float(rng.uniform(0.45, 0.8))
        im = im.resize((max(8, int(W * f)), max(8, int(H * f))), Image.BILINEAR).resize((W, H), Image.BILINEAR)
    a = np.asarray(im, np.float32)
    if rng.random() < 0.2:  # lateral chromatic aberration: red and blue one pixel apart
        a = a.copy()
        a[:, 1:, 0] = a[:, :-1, 0]
        a[:, :-1, 2] = a[:, 1:, 2]
    if rng.random() < 0.85:
        fld = _noise_field(H, W)
        oy, ox = int(rng.integers(H + 1)), int(rng.integers(W + 1))
        n = fld[oy:oy + H, ox:ox + W]
        read = float(rng.uniform(0.5, 5.0))
        shot = float(rng.uniform(0.0, 0.9))
        a = a + n * (read + shot * np.sqrt(np.maximum(a, 0)))
    im = Image.fromarray(np.clip(a + 0.5, 0, 255).astype(np.uint8))
    if rng.random() < 0.75:
        buf = io.BytesIO()
        im.save(buf, format="JPEG", quality=int(rng.integers(30, 96)))
        buf.seek(0)
        im = Image.open(buf).convert("RGB")
    return np.asarray(im, np.uint8)


# ------------------------------------------------------------------ contact sheet
def contact_sheet(n: int = 12, seed: int = 0, cols: int = 4, size: tuple[int, int] = (320, 240),
                  keypoints: bool = True, tile: tuple[int, int] | None = (240, 180)) -> Image.Image:
    """synth-2 train-split images ``0..n-1`` of dataset seed ``seed`` in a grid (keypoints
    drawn: filled visible, rings occluded; a red corner mark on chair-free rooms)."""
    pool = ModelPool(seed=4 * seed + 1)
    tiles = []
    for i in range(n):
        res = sample_image_v2(image_seed(seed, "train", i), size=size, pool=pool)
        im = draw_keypoints(res, radius=2, boxes=False) if keypoints else Image.fromarray(res.image)
        if tile is not None:
            im = im.resize(tile, Image.BILINEAR)
        if res.annotation.extras.get("chair_free"):
            ImageDraw.Draw(im).rectangle((0, 0, 9, 9), fill=(255, 0, 0))
        tiles.append(im)
    w, h = tiles[0].size
    rows = -(-n // cols)
    sheet = Image.new("RGB", (cols * w, rows * h))
    for k, im in enumerate(tiles):
        sheet.paste(im, ((k % cols) * w, (k // cols) * h))
    return sheet


if __name__ == "__main__":  # python -m seethrough_pgm.synth.looks OUT.png [N] [SEED]
    import sys

    args = sys.argv[1:]
    if not args:
        raise SystemExit("usage: python -m seethrough_pgm.synth.looks OUT.png [N] [SEED] [--plain]")
    kp = "--plain" not in args
    args = [a for a in args if a != "--plain"]
    n = int(args[1]) if len(args) > 1 else 12
    s = int(args[2]) if len(args) > 2 else 0
    contact_sheet(n, s, keypoints=kp).save(args[0], optimize=True)
