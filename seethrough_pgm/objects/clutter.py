"""Clutter meshes: furniture that is not a chair (class ``"clutter"``, no keypoints).

The keypoint network of ``synth-1`` fires on what real rooms are full of and its renders are
not: cabinets, shelving, beds, lamps, boxes and bags (the straight edges and legs of a chair
without being one). :func:`build_clutter` makes them, registered in
:mod:`seethrough_pgm.objects.models`, so ``model_from_id("clutter/cabinet/7")`` rebuilds one:

- wall pieces (:data:`WALL_STYLES`): ``cabinet`` (low, doors and handles), ``wardrobe``
  (tall), ``shelf`` (open bookshelf: sides, boards, coloured books), ``counter`` (sideboard on
  legs), ``bed`` (frame, mattress, headboard, pillow), ``radiator``;
- floor pieces (:data:`FLOOR_STYLES`): ``box`` (cardboard, plausible proportions, sometimes
  stacked two high), ``bag`` (a rounded bag with a handle), ``lamp`` (a floor lamp: base, pole,
  shade), ``bin``, ``stool`` (backless, low or bar height: seat and legs like a chair's, no
  back; a negative).

Placing them in a room is :func:`seethrough_pgm.synth.distractors.add_clutter`.
"""

from __future__ import annotations

import math

import numpy as np

from seethrough_pgm.objects.mesh import _Mesh

__all__ = ["CLUTTER_STYLES", "WALL_STYLES", "FLOOR_STYLES", "build_clutter"]

WALL_STYLES: tuple[str, ...] = ("cabinet", "wardrobe", "shelf", "counter", "bed", "radiator")
FLOOR_STYLES: tuple[str, ...] = ("box", "bag", "lamp", "bin", "stool")
CLUTTER_STYLES: tuple[str, ...] = WALL_STYLES + FLOOR_STYLES


def build_clutter(rng: np.random.Generator, style: str):
    """Mesh of one clutter model: ``(mesh, keypoints {}, params)`` as ``models._build`` wants.

    Object frame as every model's: y up, front towards -z, centred in x/z by the caller.
    """
    m = _Mesh()
    u = rng.uniform
    if style == "cabinet":
        w, h, d = u(0.6, 1.6), u(0.7, 1.1), u(0.4, 0.6)
        m.box([-w / 2, 0.05, -d / 2], [w / 2, h, d / 2], "top")
        m.box([-w / 2 + 0.02, 0, -d / 2 + 0.03], [w / 2 - 0.02, 0.05, d / 2], "frame")  # plinth
        n = max(1, int(round(w / 0.45)))
        for i in range(n):  # door fronts: a slab each, a handle each
            x0 = -w / 2 + i * w / n
            m.box([x0 + 0.01, 0.08, -d / 2 - 0.015], [x0 + w / n - 0.01, h - 0.03, -d / 2], "seat")
            hx = x0 + (0.75 if i % 2 == 0 else 0.25) * w / n
            m.box([hx - 0.01, h * 0.55, -d / 2 - 0.04], [hx + 0.01, h * 0.75, -d / 2 - 0.015], "metal")
    elif style == "wardrobe":
        w, h, d = u(0.8, 1.8), u(1.8, 2.3), u(0.5, 0.65)
        m.box([-w / 2, 0, -d / 2], [w / 2, h, d / 2], "top")
        for sx in (-1, 1):
            m.box([sx * 0.03 - 0.01, h * 0.4, -d / 2 - 0.04], [sx * 0.03 + 0.01, h * 0.6, -d / 2],
                  "metal")
        m.box([-0.005, 0.02, -d / 2 - 0.01], [0.005, h - 0.02, -d / 2], "frame")  # door seam
    elif style == "shelf":
        w, h, d = u(0.6, 1.6), u(0.8, 2.1), u(0.25, 0.4)
        t = 0.02
        for sx in (-1, 1):  # sides
            m.box([sx * w / 2 - (t if sx > 0 else 0), 0, -d / 2], [sx * w / 2 + (t if sx < 0 else 0), h, d / 2], "top")
        m.box([-w / 2, 0, d / 2 - 0.01], [w / 2, h, d / 2], "frame")  # back
        n = int(rng.integers(3, 7))
        for i in range(n + 1):
            y = 0.02 + i * (h - 0.04) / n
            m.box([-w / 2, y, -d / 2], [w / 2, y + t, d / 2], "top")
            if i < n and rng.random() < 0.75:  # a row of books
                x = -w / 2 + t + 0.01
                gap = (h - 0.04) / n - t
                while x < w / 2 - t - 0.05:
                    bw = u(0.02, 0.06)
                    bh = gap * u(0.55, 0.92)
                    m.box([x, y + t, -d / 2 + 0.03], [x + bw, y + t + bh, d / 2 - 0.03],
                          ("seat", "back", "fabric")[int(rng.integers(3))])
                    x += bw + (u(0.0, 0.01) if rng.random() < 0.85 else u(0.05, 0.2))
    elif style == "counter":
        w, h, d = u(1.0, 2.2), u(0.75, 0.95), u(0.4, 0.6)
        leg = u(0.1, 0.25)
        m.box([-w / 2, leg, -d / 2], [w / 2, h, d / 2], "top")
        for sx in (-1, 1):
            for sz in (-1, 1):
                c = np.array([sx * (w / 2 - 0.05), 0, sz * (d / 2 - 0.05)])
                m.tube(c, c + [0, leg, 0], 0.02, "metal", n=6)
        n = int(rng.integers(2, 5))
        for i in range(n):  # drawers
            x0 = -w / 2 + i * w / n
            m.box([x0 + 0.01, leg + 0.02, -d / 2 - 0.01], [x0 + w / n - 0.01, h - 0.02, -d / 2], "seat")
    elif style == "bed":
        w, L = u(0.9, 1.8), u(1.9, 2.15)
        fh, mh = u(0.15, 0.35), u(0.15, 0.25)
        # length along z; the headboard at +z (the back, against the wall), foot to the room
        m.box([-w / 2, 0.0, -L / 2], [w / 2, fh, L / 2], "frame")
        m.box([-w / 2 + 0.02, fh, -L / 2 + 0.02], [w / 2 - 0.02, fh + mh, L / 2 - 0.02], "fabric")
        hb = u(0.8, 1.3)
        m.box([-w / 2 - 0.03, 0, L / 2 - 0.06], [w / 2 + 0.03, hb, L / 2], "frame")
        m.box([-w / 2 + 0.1, fh + mh, L / 2 - 0.5], [w / 2 - 0.1, fh + mh + 0.12, L / 2 - 0.1], "seat")
        if rng.random() < 0.6:  # a duvet over most of it
            m.box([-w / 2, fh + mh - 0.05, -L / 2 - 0.01], [w / 2 + 0.01, fh + mh + 0.05, L / 2 - 0.55],
                  "back")
    elif style == "radiator":
        w, h, d = u(0.5, 1.4), u(0.4, 0.7), u(0.08, 0.12)
        n = max(4, int(w / 0.06))
        for i in range(n):
            x = -w / 2 + (i + 0.5) * w / n
            m.box([x - 0.02, 0.12, -d / 2], [x + 0.02, 0.12 + h, d / 2], "metal")
        for sx in (-1, 1):
            m.box([sx * w / 3 - 0.02, 0, -0.02], [sx * w / 3 + 0.02, 0.12, 0.02], "metal")
    elif style == "box":
        a = u(0.25, 0.7)
        w, d, h = a, a * u(0.6, 1.0), a * u(0.5, 1.0)
        m.box([-w / 2, 0, -d / 2], [w / 2, h, d / 2], "pot")
        m.box([-w / 2 - 0.002, h * 0.47, -d / 2 - 0.002], [w / 2 + 0.002, h * 0.53, d / 2 + 0.002], "fabric")
        if rng.random() < 0.35:  # a second box on top
            b = a * u(0.6, 0.95)
            m.box([-b / 2 + u(-0.05, 0.05), h, -b * 0.4], [b / 2, h + b * u(0.5, 0.9), b * 0.4], "pot")
    elif style == "bag":
        w, h, d = u(0.3, 0.55), u(0.25, 0.45), u(0.12, 0.25)
        m.blob([0, h / 2, 0], [w / 2, h / 2, d / 2], "fabric", rng, n=5)
        m.tube([-w / 4, h * 0.95, 0], [0, h * 1.3, 0], 0.012, "fabric", n=5)
        m.tube([0, h * 1.3, 0], [w / 4, h * 0.95, 0], 0.012, "fabric", n=5)
    elif style == "lamp":
        H = u(1.3, 1.8)
        m.tube([0, 0, 0], [0, 0.03, 0], u(0.12, 0.18), "metal", n=12)
        m.tube([0, 0.03, 0], [0, H, 0], 0.012, "metal", n=6)
        r0, r1 = u(0.12, 0.2), u(0.15, 0.25)
        sh = u(0.2, 0.32)
        ang = np.arange(12) * (2 * np.pi / 12)
        bot = np.stack([r1 * np.cos(ang), np.full(12, H - sh * 0.6), r1 * np.sin(ang)], 1)
        top = np.stack([r0 * np.cos(ang), np.full(12, H + sh * 0.4), r0 * np.sin(ang)], 1)
        m.surface(np.stack([bot, top], 0).transpose(1, 0, 2)[np.r_[np.arange(12), 0]], "fabric")
    elif style == "bin":
        r, h = u(0.12, 0.2), u(0.3, 0.5)
        m.tube([0, 0, 0], [0, h, 0], r, "pot", n=12)
    elif style == "stool":  # backless: a negative for the chair channels (seat, legs, no back)
        h = u(0.42, 0.5) if rng.random() < 0.6 else u(0.62, 0.78)
        r = u(0.15, 0.2)
        n_leg = int(rng.integers(3, 5))
        part = "metal" if rng.random() < 0.5 else "frame"
        if rng.random() < 0.5:
            m.tube([0, h - 0.04, 0], [0, h, 0], r, "seat", n=12)
        else:
            m.box([-r, h - 0.04, -r], [r, h, r], "seat")
        for k in range(n_leg):
            a = 2 * math.pi * (k + 0.5) / n_leg
            top = np.array([0.7 * r * math.cos(a), h - 0.04, 0.7 * r * math.sin(a)])
            bot = np.array([1.1 * r * math.cos(a), 0.0, 1.1 * r * math.sin(a)])
            m.tube(bot, top, 0.015, part, n=6)
        if h > 0.6:  # a footrest ring
            m.tube([-0.9 * r, h * 0.35, 0], [0.9 * r, h * 0.35, 0], 0.01, part, n=5)
            m.tube([0, h * 0.35, -0.9 * r], [0, h * 0.35, 0.9 * r], 0.01, part, n=5)
    else:
        raise ValueError(f"unknown clutter style {style!r}; known: {list(CLUTTER_STYLES)}")
    return m, {}, {}
