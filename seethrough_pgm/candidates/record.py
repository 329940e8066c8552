"""The one candidate record: :class:`Candidates`, frozen rows of read-only arrays.

The candidate stage makes it, inference selects among its rows (variables of the factor graph)
and re-fits them, the pipeline turns the selected rows into the mockup: one record, one
vocabulary, from the pair fit to the selection (``p`` the shape, ``L`` / ``L_init`` the fitting
losses, ``keypoints_3d`` the fitted keypoints, ``select`` and ``concatenate`` for rows,
``source`` the seed pair). :class:`CandidateBlock` is the old name of the inference-side view,
kept for users' code.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from functools import cached_property
from typing import Any

import numpy as np

from seethrough_pgm.world.boxes import box_from_points

__all__ = ["CandidateBlock", "Candidates"]


def _ro(a: Any, dtype=None) -> np.ndarray:
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Candidates:
    """Candidate objects of one image: a frozen record of read-only arrays, one row each.

    Attributes
    ----------
    cls : ndarray [N] of str
        Object class name.
    x, z, theta, scale : ndarray [N]
        Pose: floor position (m), azimuth (rad, in [-pi, pi)), scale (1 = template size).
    p : ndarray [N, k]
        Whitened shape parameters (zero-padded to the widest class when classes are mixed).
    keypoints_2d : ndarray [N, K, 2]
        Projected template keypoints in image pixels (NaN behind the camera; NaN-padded).
    keypoints_3d : ndarray [N, K, 3]
        Template keypoints in the world (metres).
    L : ndarray [N]
        Refinement objective ``L`` (lower is better); NaN before refinement.
    L_init : ndarray [N]
        The pair fit's ``L_init``.
    source : ndarray [N, 2, 2] of int
        The seed pair: ``source[n, a] = (keypoint index in the class, peak index in that
        keypoint's peak list)``; ``-1`` where a candidate has no seed pair.
    locked : ndarray [N, 2] of bool
        Hypotheses held fixed by every refinement (:func:`refine_candidates`, the pipeline's
        refits): column 0 the scale (depth hypotheses, ``CandidateConfig.depth_scales``),
        column 1 the azimuth (``CandidateConfig.azimuth_offsets_deg``). Default: none.

    Derived (read-only): :attr:`poses` ``[N, 4]``, :attr:`loss` (``L``, or ``L_init`` where a
    row is not refined: what ranks candidates for the graph), :attr:`boxes` ``[N, 7]``
    (ground-aligned 3D boxes, for the exclusions) and :attr:`name` (the class of a one-class
    set). The old inference-side names stay as aliases: ``shapes`` (``p``), ``keypoints``
    (``keypoints_3d``), ``losses`` (``loss``), ``take`` (``select``), ``concat``
    (``concatenate``).
    """

    cls: np.ndarray
    x: np.ndarray
    z: np.ndarray
    theta: np.ndarray
    scale: np.ndarray
    p: np.ndarray
    keypoints_2d: np.ndarray
    keypoints_3d: np.ndarray
    L: np.ndarray
    L_init: np.ndarray
    source: np.ndarray
    locked: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.x)
        if self.locked is None:
            object.__setattr__(self, "locked", np.zeros((n, 2), bool))
        for f in fields(self):
            v = getattr(self, f.name)
            dtype = {"source": np.int64, "cls": str, "locked": bool}.get(f.name, np.float64)
            a = _ro(v, dtype)
            if a.shape[:1] != (n,):
                raise ValueError(f"Candidates.{f.name} has {a.shape[:1]} rows, expected {n}")
            object.__setattr__(self, f.name, a)
        if self.locked.shape != (n, 2):
            raise ValueError(f"Candidates.locked must have shape ({n}, 2), got {self.locked.shape}")

    def __len__(self) -> int:
        return len(self.x)

    @property
    def poses(self) -> np.ndarray:
        """``[N, 4]`` rows of ``(x, z, theta, scale)``."""
        return np.stack([self.x, self.z, self.theta, self.scale], -1)

    @property
    def loss(self) -> np.ndarray:
        """``[N]`` the refinement loss ``L``, or the pair fit's ``L_init`` where ``L`` is not
        finite (unrefined rows): lower is better."""
        return np.where(np.isfinite(self.L), self.L, self.L_init)

    @cached_property
    def boxes(self) -> np.ndarray:
        """``[N, 7]`` ground-aligned 3D boxes: tight around :attr:`keypoints_3d` at azimuth
        :attr:`theta`, down to the floor (see :func:`seethrough_pgm.world.boxes.box_from_points`)."""
        return _ro(box_from_points(self.keypoints_3d, self.theta), np.float64)

    @property
    def name(self) -> str:
        """The class of the rows (``cls[0]``); ``""`` for no rows."""
        return str(self.cls[0]) if len(self) else ""

    def select(self, index: Any) -> Candidates:
        """Rows by integer index or boolean mask."""
        idx = np.arange(len(self))[index]
        out = Candidates(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})
        if "boxes" in self.__dict__:  # boxes given explicitly (CandidateBlock) travel along
            out.__dict__["boxes"] = _ro(self.__dict__["boxes"][idx], np.float64)
        return out

    # the old inference-side vocabulary (CandidateBlock), kept for users' code
    @property
    def shapes(self) -> np.ndarray:
        """Alias of :attr:`p`."""
        return self.p

    @property
    def keypoints(self) -> np.ndarray:
        """Alias of :attr:`keypoints_3d`."""
        return self.keypoints_3d

    @property
    def losses(self) -> np.ndarray:
        """Alias of :attr:`loss`."""
        return self.loss

    def take(self, index: Any) -> Candidates:
        """Alias of :meth:`select`."""
        return self.select(index)

    @staticmethod
    def empty(cls: str = "", n_keypoints: int = 0, n_shape: int = 0) -> Candidates:
        """No candidates (with the array shapes of a class)."""
        z = np.zeros(0)
        return Candidates(
            cls=np.zeros(0, dtype=str), x=z, z=z, theta=z, scale=z, p=np.zeros((0, n_shape)),
            keypoints_2d=np.zeros((0, n_keypoints, 2)), keypoints_3d=np.zeros((0, n_keypoints, 3)),
            L=z, L_init=z, source=np.zeros((0, 2, 2), dtype=np.int64),
        )

    @staticmethod
    def concatenate(items: Sequence[Candidates]) -> Candidates:
        """Stack candidate sets (of possibly different classes, padding ``p`` and keypoints)."""
        items = list(items)
        if not items:
            return Candidates.empty()
        k = max(c.p.shape[1] for c in items)
        K = max(c.keypoints_2d.shape[1] for c in items)

        def pad(a, width, axis, value):
            w = [(0, 0)] * a.ndim
            w[axis] = (0, width - a.shape[axis])
            return np.pad(a, w, constant_values=value)

        out = {}
        for f in fields(Candidates):
            vals = [getattr(c, f.name) for c in items]
            if f.name == "p":
                vals = [pad(v, k, 1, 0.0) for v in vals]
            elif f.name in ("keypoints_2d", "keypoints_3d"):
                vals = [pad(v, K, 1, np.nan) for v in vals]
            out[f.name] = np.concatenate(vals) if f.name != "cls" else np.concatenate([v.astype(object) for v in vals]).astype(str)
        res = Candidates(**out)
        if any("boxes" in c.__dict__ for c in items):  # explicit boxes travel along
            res.__dict__["boxes"] = _ro(np.concatenate([c.boxes for c in items]), np.float64)
        return res

    @staticmethod
    def concat(items: Sequence[Candidates]) -> Candidates:
        """Alias of :meth:`concatenate` (which needs no items; this one, like the old
        ``CandidateBlock.concat``, refuses none)."""
        if not items:
            raise ValueError("concat needs at least one block")
        return Candidates.concatenate(items)

    def to_dict(self) -> dict:
        """JSON-ready lists, one key per field."""
        return {f.name: getattr(self, f.name).tolist() for f in fields(self)}

    def __repr__(self) -> str:
        cl = ", ".join(f"{c}: {int(np.sum(self.cls == c))}" for c in sorted(set(self.cls.tolist())))
        return f"Candidates(n={len(self)}{', ' + cl if cl else ''})"



class _BlockMeta(type):
    def __instancecheck__(cls, obj: Any) -> bool:
        return isinstance(obj, Candidates)


class CandidateBlock(metaclass=_BlockMeta):
    """The old inference-side name: builds :class:`Candidates` from the old vocabulary.

    ``CandidateBlock(cls, poses, shapes, keypoints, losses, boxes=None, source=None)`` returns
    a :class:`Candidates` of class ``cls`` with those poses ``[n, 4]``, shapes (``p``),
    keypoints (``keypoints_3d`` ``[n, K, 3]``) and losses (``L`` and ``L_init``);
    ``keypoints_2d`` are NaN and there is no seed pair. ``boxes`` (default: from the keypoints,
    as :attr:`Candidates.boxes`) are kept with the rows. ``source`` is not needed any more (the
    record itself is what inference re-fits) and is ignored. ``isinstance(c, CandidateBlock)``
    holds for every :class:`Candidates`.
    """

    concat = staticmethod(Candidates.concat)

    def __new__(cls, name: str, poses: Any, shapes: Any, keypoints: Any, losses: Any,
                boxes: Any = None, source: Any = None) -> Candidates:  # noqa: ARG003
        P = np.asarray(poses, float).reshape(-1, 4)
        n = len(P)
        S = np.asarray(shapes, float)
        S = S.reshape(n, S.shape[-1] if S.ndim == 2 else -1) if n else S.reshape(0, S.shape[-1] if S.ndim == 2 else 0)
        Kp = np.asarray(keypoints, float)
        if Kp.ndim != 3 or Kp.shape[0] != n or Kp.shape[2] != 3:
            raise ValueError(f"{name}: keypoints must have shape [{n}, K, 3], got {Kp.shape}")
        L = np.asarray(losses, float).reshape(-1)
        if len(L) != n:
            raise ValueError(f"{name}: {len(L)} losses for {n} candidates")
        out = Candidates(
            cls=np.full(n, str(name)), x=P[:, 0], z=P[:, 1], theta=P[:, 2], scale=P[:, 3], p=S,
            keypoints_2d=np.full(Kp.shape[:2] + (2,), np.nan), keypoints_3d=Kp, L=L, L_init=L,
            source=np.full((n, 2, 2), -1, np.int64))
        if boxes is not None:
            out.__dict__["boxes"] = _ro(np.asarray(boxes, float).reshape(n, 7), np.float64)
        return out
