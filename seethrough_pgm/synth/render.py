"""A vectorised z-buffer rasteriser with textured rooms, domain randomisation and ground truth.

Objects are triangle meshes rasterised in NumPy: every triangle's pixel bounding box is
expanded into fragments, barycentric coordinates come from per-triangle linear forms,
depth is interpolated perspective-correctly (1/z is linear in the image) and the nearest
fragment wins per pixel (``np.minimum.at``). Triangles are two-sided. The room (floor, walls,
ceiling) is not rasterised: each pixel's ray is intersected with the room's box, which gives
exact floor-wall edges and depth without near-plane clipping.

Depth is the camera-frame z in metres (0 where nothing is hit). The instance mask holds
``i + 1`` for ``scene.objects[i]`` and 0 for the room. Triangles crossing the near plane
(:data:`NEAR`) are dropped; :func:`sample_image` removes such objects from its scenes first.

Keypoint flags (:data:`seethrough_pgm.world.schema.VISIBILITY_FLAGS`): ``outside`` when the keypoint
projects outside the image or lies behind the camera; ``visible`` when a pixel within
:data:`KEYPOINT_RADIUS` of its projection shows its own object at a depth within
``DEPTH_TOL + DEPTH_TOL_REL * depth`` of the keypoint's (the surface at the keypoint is seen;
self-occlusion by another part of the same object counts as occluded); ``occluded`` otherwise.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw

from seethrough_pgm.objects.models import (
    KEYPOINTS,
    keypoint_subset,
    model_from_id,
)
from seethrough_pgm.synth import scenes as S

# Materials, textures, looks and camera effects live in synth.appearance; their (private)
# names stay importable from here.
from seethrough_pgm.synth.appearance import (  # noqa: F401
    _KIND_ID,
    _NOISE_N,
    _PALETTES,
    _PART_PALETTES,
    _floor_texture,
    _hash2,
    _Look,
    _materials,
    _noise_field,
    _noise_texture,
    _postprocess,
    _sample_decals,
    _unit,
    _value_noise2,
    _wall_texture,
)
from seethrough_pgm.synth.occlusion import box_corners, occlusion_bin, occlusion_of_boxes
from seethrough_pgm.world.camera import Camera
from seethrough_pgm.world.geometry import object_to_world
from seethrough_pgm.world.schema import MAX_SCENE_OBJECTS, Annotation, ObjectAnnotation, Scene

__all__ = [
    "NEAR",
    "MAX_RENDER_PIXELS",
    "MAX_FRAGMENTS",
    "MAX_ROW_SPANS",
    "KEYPOINT_RADIUS",
    "DEPTH_TOL",
    "DEPTH_TOL_REL",
    "RenderResult",
    "rasterize",
    "render_scene",
    "sample_view",
    "sample_image",
    "render_image",
    "draw_keypoints",
]

#: Near plane (metres, camera z).
NEAR = 0.05
#: Pixel radius searched around a keypoint's projection for its object's surface.
KEYPOINT_RADIUS = 1
#: Depth tolerance of the keypoint visibility test: DEPTH_TOL + DEPTH_TOL_REL * depth.
DEPTH_TOL = 0.03
DEPTH_TOL_REL = 0.01
#: Largest render (4K UHD): memory is about 250 bytes per pixel (2560x1920: 1.2 GB).
MAX_RENDER_PIXELS = 3840 * 2160
#: Most (triangle, pixel) fragments one render may expand into (about 100 bytes each);
#: objects close to the camera or scaled up cover many pixels.
MAX_FRAGMENTS = 12_000_000
#: Most (triangle, pixel row) spans, found before the fragments (about 180 bytes each).
MAX_ROW_SPANS = 8_000_000


# ---------------------------------------------------------------- rasteriser
def rasterize(uv: np.ndarray, z: np.ndarray, width: int, height: int):
    """Rasterise triangles given in pixels with camera depths.

    Fragments are generated per (triangle, pixel row) span: each row's interval of the
    triangle comes from its three edge inequalities, so the work is proportional to the
    covered pixels rather than to the triangles' bounding boxes.

    Parameters
    ----------
    uv : float [T, 3, 2]
        Vertex pixel coordinates (pixel centres at integers).
    z : float [T, 3]
        Vertex camera depths (all > 0).
    width, height : int

    Returns
    -------
    zbuf : float32 [H, W]
        Nearest depth, ``inf`` where no triangle covers the pixel.
    tri : int32 [H, W]
        Index of the nearest triangle, -1 where none.
    frag_pix, frag_tri : int arrays
        Every covered (pixel, triangle) fragment (flat pixel index ``v * W + u``).
    """
    W, H = int(width), int(height)
    uv = np.asarray(uv, np.float64)
    z = np.asarray(z, np.float64)
    zbuf = np.full(H * W, np.inf, np.float32)
    tbuf = np.full(H * W, -1, np.int32)
    empty = np.zeros(0, np.int64)
    if len(uv) == 0:
        return zbuf.reshape(H, W), tbuf.reshape(H, W), empty, empty
    ax, ay = uv[:, 0, 0], uv[:, 0, 1]
    bx, by = uv[:, 1, 0], uv[:, 1, 1]
    cx, cy = uv[:, 2, 0], uv[:, 2, 1]
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    j0 = np.ceil(uv[..., 0].min(1)).clip(0, W)
    j1 = np.floor(uv[..., 0].max(1)).clip(-1, W - 1)
    i0 = np.ceil(uv[..., 1].min(1)).clip(0, H)
    i1 = np.floor(uv[..., 1].max(1)).clip(-1, H - 1)
    bh = (i1 - i0 + 1).astype(np.int64)
    keep = (np.abs(area) > 1e-10) & (j1 >= j0) & (bh > 0)
    idx = np.nonzero(keep)[0]
    if len(idx) == 0:
        return zbuf.reshape(H, W), tbuf.reshape(H, W), empty, empty
    inv_area = 1.0 / area[idx]
    ax, ay, bx, by, cx, cy = (a[idx] for a in (ax, ay, bx, by, cx, cy))
    # l0 = ((b - p) x (c - p)) / area, l1 = ((c - p) x (a - p)) / area, l2 = 1 - l0 - l1:
    # linear forms A u + B v + C in the pixel coordinates.
    A0, B0, C0 = (by - cy) * inv_area, (cx - bx) * inv_area, (bx * cy - cx * by) * inv_area
    A1, B1, C1 = (cy - ay) * inv_area, (ax - cx) * inv_area, (cx * ay - ax * cy) * inv_area
    A = np.stack([A0, A1, -A0 - A1], 1)
    B = np.stack([B0, B1, -B0 - B1], 1)
    C = np.stack([C0, C1, 1 - C0 - C1], 1)
    iz = 1.0 / z[idx]
    d0, d1 = iz[:, 0] - iz[:, 2], iz[:, 1] - iz[:, 2]
    Az, Bz, Cz = A0 * d0 + A1 * d1, B0 * d0 + B1 * d1, C0 * d0 + C1 * d1 + iz[:, 2]
    # Row spans.
    nrow = bh[idx]
    _check_fragments(int(nrow.sum()), "triangle row spans", W, H, MAX_ROW_SPANS)
    rt = np.repeat(np.arange(len(idx)), nrow)
    rv = (np.repeat(i0[idx], nrow) + np.arange(len(rt)) - np.repeat(np.cumsum(nrow) - nrow, nrow))
    rhs = -(B[rt] * rv[:, None] + C[rt])  # A u >= rhs
    Ar = A[rt]
    eps = 1e-7
    with np.errstate(divide="ignore", invalid="ignore"):
        q = rhs / Ar
    lo = np.where(Ar > eps, q, -np.inf).max(1)
    hi = np.where(Ar < -eps, q, np.inf).min(1)
    flat_bad = ((np.abs(Ar) <= eps) & (rhs > 1e-6)).any(1)
    ju0 = np.maximum(np.ceil(lo - 1e-6), j0[idx][rt])
    ju1 = np.minimum(np.floor(hi + 1e-6), j1[idx][rt])
    cnt = np.where(flat_bad, 0, ju1 - ju0 + 1).clip(0).astype(np.int64)
    total = int(cnt.sum())
    _check_fragments(total, "fragments", W, H, MAX_FRAGMENTS)
    if total == 0:
        return zbuf.reshape(H, W), tbuf.reshape(H, W), empty, empty
    ft = np.repeat(rt, cnt)
    fv = np.repeat(rv.astype(np.int64), cnt)
    fu = (np.repeat(ju0.astype(np.int64), cnt) + np.arange(total, dtype=np.int64)
          - np.repeat(np.cumsum(cnt) - cnt, cnt))
    u = fu.astype(np.float64)
    v = fv.astype(np.float64)
    invz = Az[ft] * u + Bz[ft] * v + Cz[ft]
    ok = invz > 0
    pix = (fv * W + fu)[ok]
    depth = (1.0 / invz[ok]).astype(np.float32)
    ftri = idx[ft[ok]]
    np.minimum.at(zbuf, pix, depth)
    win = depth <= zbuf[pix]
    # Ties at equal depth: the larger triangle index wins, deterministically.
    np.maximum.at(tbuf, pix[win], ftri[win].astype(np.int32))
    return zbuf.reshape(H, W), tbuf.reshape(H, W), pix, ftri


def _check_fragments(n: int, what: str, W: int, H: int, cap: int) -> None:
    if n > cap:
        raise ValueError(f"the scene expands into {n:,} {what} at {W}x{H}; at most "
                         f"{cap:,} (render smaller, or with fewer or farther objects)")


# ---------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class RenderResult:
    """One rendered image with its ground truth.

    Attributes
    ----------
    image : uint8 [H, W, 3]
    depth : float32 [H, W]
        Camera z in metres (0 where nothing is hit).
    instance : int16 [H, W]
        ``i + 1`` for ``scene.objects[i]``, 0 for the room.
    surface : uint8 [H, W]
        0 none, 1 floor, 2 wall, 3 ceiling, 4 object (for camera-estimation checks).
    annotation : Annotation
        Scene, camera, and per-object keypoints, flags, boxes and occlusion.
    timings : dict
        Seconds spent per stage.
    """

    image: np.ndarray
    depth: np.ndarray
    instance: np.ndarray
    surface: np.ndarray
    annotation: Annotation
    timings: dict = field(default_factory=dict)

    @property
    def camera(self) -> Camera:
        return self.annotation.camera

    @property
    def scene(self) -> Scene:
        return self.annotation.scene

    def keypoints(self, cls: str = "chair", names: tuple[str, ...] | None = None):
        """``(xy [n, K, 2], visible [n, K] bool)`` of every object of a class.

        ``names`` selects a subset (e.g. ``CHAIR8``); outside or occluded points stay in ``xy``
        (use the flags).
        """
        sel = keypoint_subset(names, cls) if names is not None else np.arange(len(KEYPOINTS[cls]))
        anns = self.annotation.for_class(cls)
        xy = np.array([a.keypoints_2d[sel] for a in anns]).reshape(-1, len(sel), 2)
        vis = np.array([a.visible_mask[sel] for a in anns]).reshape(-1, len(sel))
        return xy, vis


# ---------------------------------------------------------------- rendering
def _gather(scene: Scene):
    models = [model_from_id(o.model_id) for o in scene.objects]
    Vs, Fs, obj, part = [], [], [], []
    n = 0
    for i, (o, m) in enumerate(zip(scene.objects, models, strict=True)):
        p = o.pose
        Vs.append(object_to_world(m.vertices, p.x, p.z, p.theta, p.s))
        Fs.append(m.faces + n)
        obj.append(np.full(len(m.faces), i, np.int32))
        part.append(m.parts)
        n += len(m.vertices)
    if not Vs:
        return models, np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int32), np.zeros(0, np.int8)
    return models, np.concatenate(Vs), np.concatenate(Fs), np.concatenate(obj), np.concatenate(part)


def _room_hits(camera: Camera, room, rays: np.ndarray):
    """Depth [P], surface id [P] (1 floor, 2 wall, 3 ceiling), hit points [P, 3], wall axis [P].

    The camera is inside the room's box, so each ray leaves it through exactly one face: the
    nearest positive exit along y (floor or ceiling), x and z.
    """
    C = camera.center.astype(np.float32)
    d = rays
    with np.errstate(divide="ignore", invalid="ignore"):
        if room is None:
            t = np.where(d[:, 1] < 0, -C[1] / d[:, 1], np.inf).astype(np.float32)
            k = np.zeros(len(d), np.int64)
        else:
            ty = np.where(d[:, 1] < 0, -C[1] / d[:, 1], (room.height - C[1]) / d[:, 1])
            tx = np.where(d[:, 0] < 0, (room.x_min - C[0]) / d[:, 0], (room.x_max - C[0]) / d[:, 0])
            tz = np.where(d[:, 2] < 0, (room.z_min - C[2]) / d[:, 2], (room.z_max - C[2]) / d[:, 2])
            T = np.stack([ty, tx, tz], 1)
            T[~(T > 0)] = np.inf
            k = T.argmin(1)
            t = np.take_along_axis(T, k[:, None], 1)[:, 0].astype(np.float32)
    surf = np.where(k == 0, np.where(d[:, 1] < 0, 1, 3), 2).astype(np.uint8)
    fin = np.isfinite(t)
    surf[~fin] = 0
    X = C + np.where(fin, t, 0)[:, None] * d
    return t, surf, X, k


def _shade_room(X, k, surf, look: _Look, scene: Scene, models, room) -> np.ndarray:
    P = len(X)
    col = np.zeros((P, 3), np.float32)
    fl = surf == 1
    if fl.any():
        c = _floor_texture(X[fl, 0], X[fl, 2], look)
        # Soft contact shadows under objects (ambient occlusion stand-in), evaluated only on
        # floor pixels near each object.
        if scene.objects:
            px, pz = X[fl, 0], X[fl, 2]
            shade = np.ones(fl.sum(), np.float32)
            for o in scene.objects:
                w, _, dp = o.dims
                p = o.pose
                R = p.s * 0.5 * math.hypot(w, dp) + 0.3
                dx, dz = px - p.x, pz - p.z
                near = np.nonzero((np.abs(dx) < R) & (np.abs(dz) < R))[0]
                if len(near) == 0:
                    continue
                dx, dz = dx[near], dz[near]
                cs, sn = math.cos(p.theta), math.sin(p.theta)
                lx = (cs * dx - sn * dz) / p.s
                lz = (sn * dx + cs * dz) / p.s
                dd = np.maximum(np.maximum(np.abs(lx) - w / 2, np.abs(lz) - dp / 2), 0)
                shade[near] *= 1 - look.shadow * np.exp(-(dd / 0.12) ** 2)
            c = c * shade[:, None]
        col[fl] = c
    wl = surf == 2
    if wl.any():
        xwall = k[wl] == 1  # walls at x = const run along z
        u = np.where(xwall, X[wl, 2], X[wl, 0])
        wall = extent = None
        if room is not None:
            # Which wall: 0 x_min, 1 x_max, 2 z_min, 3 z_max (from the hit point).
            xw = X[wl]
            wall = np.where(xwall, np.where(xw[:, 0] < (room.x_min + room.x_max) / 2, 0, 1),
                            np.where(xw[:, 2] < (room.z_min + room.z_max) / 2, 2, 3))
            extent = np.array([[room.z_min, room.z_max]] * 2 + [[room.x_min, room.x_max]] * 2)
        col[wl] = _wall_texture(u, X[wl, 1], look, wall, extent) * np.where(xwall, 0.93, 1.0)[:, None]
    col[surf == 3] = look.ceil_col
    col[surf == 0] = [0.7, 0.75, 0.8]
    return col * np.float32(look.ambient + look.diffuse * 0.6) * look.light_col.astype(np.float32)


def render_scene(scene: Scene, camera: Camera, rng: np.random.Generator | int | None = None,
                 size: tuple[int, int] | None = None, randomize: bool = True,
                 postprocess: bool = True) -> RenderResult:
    """Render a scene from a camera, with per-image ground truth.

    Parameters
    ----------
    scene : Scene
        Objects (their meshes are rebuilt from their model ids) and optional room.
    camera : Camera
    rng : Generator or int, optional
        Appearance randomness (materials, textures, light, noise, blur, JPEG); default seed 0.
    size : (width, height), optional
        Render at this size (the camera is resized to it).
    randomize : bool
        Domain randomisation; False gives a fixed plain look.
    postprocess : bool
        Apply noise, blur and JPEG (False keeps the clean render).

    Returns
    -------
    RenderResult

    Raises
    ------
    ValueError
        Beyond :data:`MAX_RENDER_PIXELS`, :data:`seethrough_pgm.world.schema.MAX_SCENE_OBJECTS`,
        :data:`MAX_ROW_SPANS` or :data:`MAX_FRAGMENTS`, before the expensive work.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(0 if rng is None else rng)
    if size is not None:
        camera = camera.resized(*size)
    W, H = camera.width, camera.height
    if W * H > MAX_RENDER_PIXELS:
        raise ValueError(f"render size {W}x{H} is {W * H / 1e6:.1f} Mpx; at most "
                         f"{MAX_RENDER_PIXELS / 1e6:.1f} Mpx (3840x2160)")
    if len(scene.objects) > MAX_SCENE_OBJECTS:
        raise ValueError(f"the scene has {len(scene.objects)} objects; at most {MAX_SCENE_OBJECTS}")
    look = _Look.sample(rng, randomize)
    models, V, F, tri_obj, tri_part = _gather(scene)
    timings = {}
    Xc = camera.to_camera(V)
    tri_z = Xc[F, 2] if len(F) else np.zeros((0, 3))
    front = np.all(tri_z > NEAR, 1)
    uvw = Xc @ np.ascontiguousarray(camera.K.T)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    sel = np.nonzero(front)[0]
    zbuf, tbuf, fpix, ftri = rasterize(uv[F[sel]], tri_z[sel], W, H)
    timings["raster"] = time.perf_counter() - t0

    # Room by ray casting, for the pixels no object covers (objects stand inside the room).
    t1 = time.perf_counter()
    jj, ii = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    tri_flat = tbuf.ravel()
    obj_px = tri_flat >= 0
    bg = ~obj_px
    M = (camera.R.T @ np.linalg.inv(camera.K)).astype(np.float32)
    rays = (np.stack([jj.ravel(), ii.ravel(), np.ones(H * W, np.float32)], 1)
            @ np.ascontiguousarray(M.T))
    t_room, surf_bg, Xr, k = _room_hits(camera, scene.room, rays[bg])
    depth = np.zeros(H * W, np.float32)
    depth[obj_px] = zbuf.ravel()[obj_px]
    depth[bg] = np.where(np.isfinite(t_room), t_room, 0)
    instance = np.zeros(H * W, np.int16)
    tri_g = sel[tri_flat[obj_px]]
    instance[obj_px] = tri_obj[tri_g] + 1
    surface = np.full(H * W, 4, np.uint8)
    surface[bg] = surf_bg
    timings["room"] = time.perf_counter() - t1

    # Shading.
    t2 = time.perf_counter()
    col = np.zeros((H * W, 3), np.float32)
    col[bg] = _shade_room(Xr, k, surf_bg, look, scene, models, scene.room)
    if obj_px.any():
        cols, kinds = _materials(models, look.seed)
        tg = tri_g
        # Face normals once per drawn triangle, turned towards the camera (two-sided faces).
        drawn, inv = np.unique(tg, return_inverse=True)
        tv = V[F[drawn]]
        fn = np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
        fn *= np.sign(((camera.center - tv.mean(1)) * fn).sum(1, keepdims=True) + 1e-12)
        nrm = fn[inv]
        Xp = camera.center + rays[obj_px] * depth[obj_px, None]
        view = camera.center - Xp
        o, pt = tri_obj[tg], tri_part[tg]
        albedo = cols[o, pt]
        kind = kinds[o, pt]
        # Procedural surface texture by material kind (world-anchored, so it moves with objects).
        qi = np.floor(Xp * 60).astype(np.int64)
        fine = _hash2(qi[:, 0] * 7919 + qi[:, 1], qi[:, 2], look.seed)
        grain = 0.5 + 0.5 * np.sin(40 * (Xp[:, 0] + Xp[:, 2]) + 12 * Xp[:, 1] + o)
        tex = np.ones(len(o))
        tex = np.where(kind == _KIND_ID["wood"], 0.85 + 0.2 * grain, tex)
        tex = np.where(kind == _KIND_ID["fabric"], 0.88 + 0.2 * fine, tex)
        tex = np.where(kind == _KIND_ID["leaf"], 0.7 + 0.5 * fine, tex)
        diff = np.clip(nrm @ look.light_dir, 0, None)
        spec = np.where(np.isin(kind, [_KIND_ID["metal"], _KIND_ID["plastic"]]),
                        np.clip((nrm * _unit_rows(view)).sum(1), 0, 1) ** 20 * 0.35, 0)
        shade = look.ambient + look.diffuse * diff
        col[obj_px] = albedo * tex[:, None] * shade[:, None] * look.light_col + spec[:, None]
    img = col.reshape(H, W, 3)
    if randomize and look.vignette > 0:
        r2 = ((jj - W / 2) ** 2 + (ii - H / 2) ** 2) / np.float32((W / 2) ** 2 + (H / 2) ** 2)
        img = img * (1 - np.float32(look.vignette) * r2)[..., None]
    # Gamma through a lookup table on 8-bit values (a float power per pixel is slow).
    lut = (np.linspace(0, 1, 256) ** look.gamma * 255 + 0.5).astype(np.uint8)
    image = lut[(np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)]
    timings["shade"] = time.perf_counter() - t2

    t3 = time.perf_counter()
    if postprocess and randomize:
        image = _postprocess(image, look, rng)
    timings["post"] = time.perf_counter() - t3

    t4 = time.perf_counter()
    instance2 = instance.reshape(H, W)
    depth2 = depth.reshape(H, W)
    ann = _annotate(scene, camera, models, instance2, depth2, V, F, tri_obj, fpix, ftri, sel, uv,
                    front)
    timings["annotate"] = time.perf_counter() - t4
    timings["total"] = time.perf_counter() - t0
    return RenderResult(image, depth2, instance2, surface.reshape(H, W), ann, timings)


def _unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def _annotate(scene, camera, models, instance, depth, V, F, tri_obj, fpix, ftri, sel, uv, front):
    W, H = camera.width, camera.height
    N = len(scene.objects)
    if N == 0:
        return Annotation(scene=scene, camera=camera, objects=())
    # Pixels each object covers when rendered alone (inside the image).
    alone = np.zeros(N, np.int64)
    if len(fpix):
        # distinct (object, pixel) pairs; an [N, H*W] mask would cost N bytes per pixel
        key = np.unique(tri_obj[sel[ftri]].astype(np.int64) * (H * W) + fpix)
        alone = np.bincount(key // (H * W), minlength=N)
    visible_px = np.bincount(instance.ravel(), minlength=N + 1)[1:]
    # Amodal boxes from the projected vertices in front of the camera, per object at once.
    owner_v = np.repeat(np.arange(N), [len(m.vertices) for m in models])
    ok = camera.to_camera(V)[:, 2] > NEAR
    amin = np.full((N, 2), np.inf)
    amax = np.full((N, 2), -np.inf)
    np.minimum.at(amin, owner_v[ok], uv[ok])
    np.maximum.at(amax, owner_v[ok], uv[ok])
    # Visible boxes from the instance mask (pixel edges).
    ys, xs = np.nonzero(instance)
    ids = instance[ys, xs].astype(np.int64) - 1
    vmin = np.full((N, 2), np.inf)
    vmax = np.full((N, 2), -np.inf)
    pts = np.stack([xs, ys], 1).astype(float)
    np.minimum.at(vmin, ids, pts - 0.5)
    np.maximum.at(vmax, ids, pts + 0.5)
    boxes = box_corners(scene.objects)
    occ = occlusion_of_boxes(camera, boxes, boxes, exclude=np.arange(N))
    # Keypoints of every object, flagged in one pass.
    kws = [object_to_world(m.keypoints, o.pose.x, o.pose.z, o.pose.theta, o.pose.s).reshape(-1, 3)
           for o, m in zip(scene.objects, models, strict=True)]
    counts = [len(k) for k in kws]
    kw_all = np.concatenate(kws) if sum(counts) else np.zeros((0, 3))
    kuv_all = camera.project(kw_all).reshape(-1, 2)
    owner_k = np.repeat(np.arange(N), counts)
    flags_all = _keypoint_flags(camera, kw_all, kuv_all, instance, depth, owner_k)
    kstart = np.cumsum([0] + counts)
    anns = []
    for i, m in enumerate(models):
        box_a = tuple(float(v) for v in (*amin[i], *amax[i])) if np.isfinite(amin[i]).all() else None
        box_v = tuple(float(v) for v in (*vmin[i], *vmax[i])) if visible_px[i] > 0 else None
        ks = slice(kstart[i], kstart[i + 1])
        measure = float(occ[i])
        if not np.isfinite(measure):
            measure, b = 0.0, "low"
        else:
            b = occlusion_bin(measure)
        vf = float(visible_px[i] / alone[i]) if alone[i] > 0 else 0.0
        anns.append(ObjectAnnotation(
            index=i, keypoint_names=m.keypoint_names, keypoints_3d=kws[i],
            keypoints_2d=kuv_all[ks], visibility=flags_all[ks], box_amodal=box_a,
            box_visible=box_v, visible_fraction=vf, occlusion=measure, occlusion_bin=b,
            pixels=int(visible_px[i]),
            extras={"pixels_alone": int(alone[i]), "in_view": bool(alone[i] > 0),
                    "box_3d": np.round(boxes[i], 4).tolist()}))
    return Annotation(scene=scene, camera=camera, objects=tuple(anns))


def _keypoint_flags(camera, kw, kuv, instance, depth, owner) -> tuple[str, ...]:
    """Flags of keypoints ``kw`` [K, 3] of objects ``owner`` (index or [K] indices), vectorised."""
    K = len(kw)
    if K == 0:
        return ()
    owner = np.broadcast_to(np.asarray(owner), (K,))
    H, W = instance.shape
    inside = camera.in_image(kuv)
    zk = camera.depth(kw)
    ok = inside & (zk > NEAR)
    r = KEYPOINT_RADIUS
    c = np.where(ok[:, None], np.round(np.nan_to_num(kuv)), 0).astype(np.int64)
    off = np.arange(-r, r + 1)
    uu = np.clip(c[:, 0, None, None] + off[None, None, :], 0, W - 1)  # [K, 1, w]
    vv = np.clip(c[:, 1, None, None] + off[None, :, None], 0, H - 1)  # [K, w, 1]
    m = instance[vv, uu] == (owner + 1)[:, None, None]
    d = depth[vv, uu]
    tol = (DEPTH_TOL + DEPTH_TOL_REL * zk)[:, None, None]
    seen = np.any(m & (np.abs(d - zk[:, None, None]) < tol), axis=(1, 2))
    return tuple("outside" if not o else ("visible" if v else "occluded")
                 for o, v in zip(ok, seen, strict=True))


# ---------------------------------------------------------------- sampling
def sample_view(seed: int | np.random.Generator, size: tuple[int, int] = (320, 240),
                families=None, family: str | None = None, pool=None) -> tuple[Scene, Camera]:
    """A random scene with a room and a camera looking at it (objects too close removed).

    Objects whose 3D box reaches within 0.3 m of the camera plane while partly in front of it
    are removed, so nothing is cut by the near plane.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    kw = {} if families is None else {"families": families}
    scene = S.generate_scene(rng, family=family, pool=pool, **kw)
    cam = S.sample_camera(scene, rng, *size)
    keep = []
    for o in scene.objects:
        z = cam.depth(o.box3d())
        if z.max() > 0 and z.min() < 0.3:
            continue
        keep.append(o)
    scene = Scene(tuple(keep), None, scene.layout, None if isinstance(seed, np.random.Generator) else seed)
    return S.fit_room(scene, cam, rng), cam


def _drop_out_of_view(res: RenderResult) -> RenderResult:
    """Remove objects that cover no pixel even alone (outside the view) and re-index."""
    ann = res.annotation
    keep = [a.index for a in ann.objects if a.extras.get("in_view", True)]
    if len(keep) == len(ann.objects):
        return res
    lut = np.zeros(len(ann.objects) + 1, np.int16)
    lut[np.array(keep, int) + 1] = np.arange(1, len(keep) + 1)
    instance = lut[res.instance]
    scene = Scene(tuple(ann.scene.objects[i] for i in keep), ann.scene.room, ann.scene.layout,
                  ann.scene.seed)
    boxes = box_corners(scene.objects)
    occ = occlusion_of_boxes(ann.camera, boxes, boxes, exclude=np.arange(len(keep)))
    objs = []
    for new, old in enumerate(keep):
        a = ann.objects[old]
        m = float(occ[new]) if np.isfinite(occ[new]) else 0.0
        objs.append(ObjectAnnotation(
            index=new, keypoint_names=a.keypoint_names, keypoints_3d=a.keypoints_3d,
            keypoints_2d=a.keypoints_2d, visibility=a.visibility, box_amodal=a.box_amodal,
            box_visible=a.box_visible, visible_fraction=a.visible_fraction, occlusion=m,
            occlusion_bin=occlusion_bin(m), pixels=a.pixels, extras=a.extras))
    new_ann = Annotation(scene=scene, camera=ann.camera, objects=tuple(objs), image=ann.image,
                         seed=ann.seed, extras=ann.extras)
    return RenderResult(res.image, res.depth, instance, res.surface, new_ann, res.timings)


def sample_image(seed: int, size: tuple[int, int] = (320, 240), families=None,
                 family: str | None = None, pool=None, randomize: bool = True) -> RenderResult:
    """One random annotated image in one call (deterministic in ``seed``).

    Objects entirely out of view are dropped from the annotation's scene; fully occluded
    objects in view are kept (their keypoints are flagged occluded).

    Examples
    --------
    >>> res = sample_image(0, size=(160, 120))
    >>> res.image.shape, res.instance.shape
    ((120, 160, 3), (120, 160))
    """
    rng = np.random.default_rng([int(seed), 1])
    scene, cam = sample_view(rng, size, families=families, family=family, pool=pool)
    scene = Scene(scene.objects, scene.room, scene.layout, int(seed))
    return render_image(scene, cam, seed, randomize=randomize)


def render_image(scene: Scene, camera: Camera, seed: int, size: tuple[int, int] | None = None,
                 randomize: bool = True) -> RenderResult:
    """One annotated dataset image of a given scene and camera, as :func:`sample_image` makes
    its own (and ``seethrough synth --scenes`` a user's).

    The appearance comes from ``seed`` alone (recorded as the annotation's ``seed`` and
    ``render_seed``), so ``seethrough render ANN.json ANN.json --seed render_seed`` re-renders
    the image; objects entirely out of view are dropped from the annotation's scene.

    Parameters
    ----------
    scene : Scene
    camera : Camera
    seed : int
        Appearance seed (materials, textures, light, noise, blur, JPEG).
    size : (width, height), optional
        Render at this size (the camera is resized to it).
    randomize : bool
        Domain randomisation; False gives a fixed plain look.
    """
    res = render_scene(scene, camera, rng=int(seed), size=size, randomize=randomize)
    res = _drop_out_of_view(res)
    a = res.annotation
    ann = Annotation(a.scene, a.camera, a.objects, a.image, int(seed),
                     {**a.extras, "render_seed": int(seed), "randomize": bool(randomize)})
    return RenderResult(res.image, res.depth, res.instance, res.surface, ann, res.timings)


# ---------------------------------------------------------------- drawing
def draw_keypoints(result: RenderResult, radius: int = 3, boxes: bool = True) -> Image.Image:
    """The image with keypoints drawn: filled = visible, hollow = occluded; boxes optional."""
    im = Image.fromarray(result.image).convert("RGB")
    dr = ImageDraw.Draw(im)
    cmap = [(255, 60, 60), (255, 160, 0), (255, 255, 0), (0, 220, 0), (0, 200, 255), (60, 60, 255),
            (200, 0, 255), (255, 0, 160), (255, 255, 255), (0, 0, 0)]
    for a in result.annotation.objects:
        if boxes and a.box_visible is not None and a.keypoint_names:
            dr.rectangle(a.box_visible, outline=(255, 255, 255))
        for k, (p, f) in enumerate(zip(a.keypoints_2d, a.visibility, strict=True)):
            if f == "outside":
                continue
            c = cmap[k % len(cmap)]
            bb = (p[0] - radius, p[1] - radius, p[0] + radius, p[1] + radius)
            if f == "visible":
                dr.ellipse(bb, fill=c, outline=(0, 0, 0))
            else:
                dr.ellipse(bb, outline=c, width=1)
    return im

