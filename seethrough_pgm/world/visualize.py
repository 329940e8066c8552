"""Pictures of a mockup: the image with projected wireframes, and a top view.

Colours mark the round of refined selection that selected an object (round 1 green, 2
orange, 3 magenta, then blue); ground truth, where given, is grey.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from seethrough_pgm.world.boxes import box_corners_3d, box_corners_xz
from seethrough_pgm.world.geometry import front_direction
from seethrough_pgm.world.scene_objects import SceneObjects

__all__ = ["ITERATION_COLOURS", "box_corners_3d", "overlay_png", "topview_png"]

ITERATION_COLOURS = ("#1fbf3f", "#ff8c00", "#e01ee0", "#1f6fff", "#00c8c8")
_BOX_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
              (0, 4), (1, 5), (2, 6), (3, 7)]


def _colour(it: int) -> str:
    return ITERATION_COLOURS[min(max(int(it), 1), len(ITERATION_COLOURS)) - 1]


def _skeleton(names: Sequence[str]) -> list[tuple[int, int]]:
    """Edges between named keypoints: left-right pairs and each side's top-to-floor chain."""
    names = list(names)
    edges = []
    for i, n in enumerate(names):
        if "left" in n and n.replace("left", "right") in names:
            edges.append((i, names.index(n.replace("left", "right"))))
    for side in ("left", "right"):
        chain = [("back_top_", "seat_front_"), ("seat_front_", "leg_front_"),
                 ("back_top_", "leg_rear_"), ("top_front_", "leg_front_"), ("top_rear_", "leg_rear_"),
                 ("top_front_", "top_rear_")]
        for a, b in chain:
            if a + side in names and b + side in names:
                edges.append((names.index(a + side), names.index(b + side)))
    return edges


def _figure(w: int, h: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dpi = 100
    fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    ax = fig.add_axes([0, 0, 1, 1])
    return fig, ax, plt


def overlay_png(image: np.ndarray, mockup, camera, path: str | Path,
                keypoint_names: dict | None = None, truth=None, scale: int = 2) -> Path:
    """Write the image with each object's projected box and keypoint skeleton (PIL, fast).

    Parameters
    ----------
    image : array [H, W, 3] uint8
    mockup : SceneMockup
    camera : Camera
    path : output PNG
    keypoint_names : mapping class -> keypoint names, optional
        For the skeleton lines (otherwise only the box and the keypoints are drawn).
    truth : schema.Scene, optional
        Ground-truth boxes drawn thin and grey.
    scale : int
        Output magnification (small renders are hard to read at 1x).
    """
    img = np.asarray(image)
    H, W = img.shape[:2]
    s = int(max(1, scale))
    im = Image.fromarray(img).convert("RGB").resize((W * s, H * s), Image.BILINEAR)
    draw = ImageDraw.Draw(im, "RGBA")

    def px(uv):  # image pixel centres are integers; the scaled image's too
        return (float((uv[0] + 0.5) * s - 0.5), float((uv[1] + 0.5) * s - 0.5))

    def seg(p, q, col, w):
        if np.all(np.isfinite(p)) and np.all(np.isfinite(q)):
            draw.line([px(p), px(q)], fill=col, width=w)

    def rgba(hexcol, a=255):
        h = hexcol.lstrip("#")
        return tuple(int(h[i:i + 2], 16) for i in (0, 2, 4)) + (a,)

    if truth is not None:
        so = SceneObjects.from_scene(truth)
        for c in box_corners_3d(so.boxes):
            uv = camera.project(c)
            for a, b in _BOX_EDGES:
                seg(uv[a], uv[b], (200, 200, 200, 200), max(1, s // 2))
    for o in mockup.objects:
        col = rgba(_colour(o.iteration))
        uv = camera.project(box_corners_3d(o.box[None])[0])
        for a, b in _BOX_EDGES:
            seg(uv[a], uv[b], col[:3] + (170,), max(1, s // 2))
        if o.keypoints_3d is not None:
            kp = camera.project(o.keypoints_3d)
            names = (keypoint_names or {}).get(o.cls)
            if names is not None and len(names) == len(kp):
                for a, b in _skeleton(names):
                    seg(kp[a], kp[b], col, 2 * s)
            r = 1.5 * s
            for q in kp[np.isfinite(kp).all(1)]:
                x, y = px(q)
                draw.ellipse([x - r, y - r, x + r, y + r], fill=col, outline=(0, 0, 0, 255))
        fin = uv[np.isfinite(uv).all(1)]
        if len(fin):
            x, y = px(fin.min(0))
            label = f"{o.cls} {o.score:.2f}"
            tw = 6 * len(label)
            draw.rectangle([x, y - 11, x + tw, y], fill=col[:3] + (190,))
            draw.text((x + 1, y - 11), label, fill=(255, 255, 255, 255))
    path = Path(path)
    im.save(path, compress_level=1)  # zlib level 6 costs ~0.5 s on a noisy render
    return path


def topview_png(mockup, path: str | Path, camera=None, truth=None, size: int = 480) -> Path:
    """Write a top view, seen from above (z up the page, away from the camera; +x to the left,
    as in the image of a camera looking along +z) of the mockup.

    Objects are their box footprints with a stroke from the centre toward the front; ground
    truth (``schema.Scene``) grey; the camera (position and field of view) in black.
    """
    from matplotlib.patches import Polygon

    fig, ax, plt = _figure(size, size)
    pts = []

    def draw(boxes, yaws, colours, fill_alpha, lw):
        if len(boxes) == 0:
            return
        for c, y, col, b in zip(box_corners_xz(boxes), yaws, colours, boxes, strict=True):
            ax.add_patch(Polygon(c, closed=True, facecolor=col, edgecolor=col, alpha=fill_alpha, lw=lw))
            ax.add_patch(Polygon(c, closed=True, fill=False, edgecolor=col, lw=lw))
            f = front_direction(y)
            r = max(b[2], b[3])
            ax.plot([b[0], b[0] + f[0] * r * 1.2], [b[1], b[1] + f[2] * r * 1.2], color=col, lw=lw)
            pts.append(c)

    if truth is not None:
        so = truth if isinstance(truth, SceneObjects) else SceneObjects.from_scene(truth)
        draw(so.boxes, so.yaw, ["#9a9a9a"] * len(so), 0.35, 1.0)
    draw(mockup.boxes, mockup.poses[:, 2], [_colour(o.iteration) for o in mockup.objects], 0.25, 1.5)
    if camera is not None:
        C = camera.center
        W, H = camera.size
        corners = camera.ground_points(np.array([[0, H - 1], [W - 1, H - 1]], float))
        far = camera.rays(np.array([[0, H / 2], [W - 1, H / 2]], float))
        ax.plot([C[0]], [C[2]], "k^", ms=6)
        for r in far:
            d = np.array([r[0], r[2]])
            d = d / (np.linalg.norm(d) + 1e-12)
            ax.plot([C[0], C[0] + 8 * d[0]], [C[2], C[2] + 8 * d[1]], "k--", lw=0.6)
        pts.append(np.array([[C[0], C[2]]]))
        if np.all(np.isfinite(corners)):
            pts.append(corners[:, [0, 2]])
    if pts:
        allp = np.concatenate(pts)
        lo, hi = allp.min(0) - 0.7, allp.max(0) + 0.7
        c, r = (lo + hi) / 2, max(hi - lo) / 2
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
    ax.invert_xaxis()  # seen from above: +x points left when z points up the page
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.tick_params(labelsize=6, direction="in", pad=-12)
    ax.text(0.01, 0.99, "top view (m): colour = round selected, grey = ground truth",
            transform=ax.transAxes, va="top", fontsize=7)
    path = Path(path)
    fig.savefig(path, dpi=100, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return path
