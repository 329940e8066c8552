"""Procedural tables (8 keypoints) and the occluders without keypoints: sofas, plants, partitions.

Each builder takes the model's generator and the style and returns ``(mesh, keypoints by name,
params)`` as :func:`seethrough_pgm.objects.models._build` wants.
"""

from __future__ import annotations

import itertools

import numpy as np

from seethrough_pgm.objects.mesh import _Mesh

__all__: list[str] = []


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
