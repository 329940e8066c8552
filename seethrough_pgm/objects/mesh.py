"""Triangle-mesh building for the procedural models: boxes, tubes, surfaces, blobs, material slots.

A :class:`_Mesh` collects parts (vertices, faces, the material slot of each face and each
part's axis-aligned box); :meth:`_Mesh.build` concatenates them. The chair, table, occluder and
clutter builders (:mod:`~seethrough_pgm.objects.chairs`, :mod:`~seethrough_pgm.objects.furniture`,
:mod:`~seethrough_pgm.objects.clutter`) draw with it; :mod:`~seethrough_pgm.objects.models`
turns the result into an ``ObjectModel``.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = ["PART_NAMES"]

#: Material slots of mesh faces (the renderer gives each slot of each object a material).
PART_NAMES: tuple[str, ...] = ("frame", "seat", "back", "metal", "fabric", "pot", "leaf", "top")
_P = {n: i for i, n in enumerate(PART_NAMES)}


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
