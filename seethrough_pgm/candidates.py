"""Candidate object detection (paper, Section "Candidate Object Detection").

Stage (ii): lift detected 2D keypoints to 3D template candidates.

1. **Initial proposals.** Every pair of detected keypoints of *different* types ``(u, v)`` is
   fitted with the paper's ``L_init`` (alpha_1 = alpha_2 = 1)::

       L_init = sum_{i in {u,v}} |z_i - q_i|^2 / W^2 + alpha_1 (s - 1)^2 + alpha_2 |p|^2

   over floor translation (x, z), azimuth theta, scale s and whitened shape p. Units: image
   residuals in pixels divided by the image width ``W``; ``p`` in standard deviations of the
   template's PCA. Two points leave the azimuth ambiguous, so every pair starts from
   ``n_starts`` azimuths (translation initialised by intersecting each keypoint's ray with the
   horizontal plane at its template height) and the distinct minima are kept.
2. **Refinement** against soft keypoint maps with the paper's ``L``::

       L = sum_{i=1..K} (1 - m_i(z_i))^2 + alpha_1 (s - 1)^2 + alpha_2 |p|^2

   coarse to fine (maps blurred first), then ``L < tau_u`` filtering, near-duplicate merging
   (greedy by L) and a per-image cap.
3. **Refined fitting with the scene prior** (:func:`refine_candidates` with ``fixed=``): the
   max-mixture term of the pair prior against fixed, already selected objects is added to
   ``L_reg``, its component ``k*`` re-chosen at every iteration.

Every pair and start is solved together: one batched Levenberg-Marquardt in torch with an
analytic Jacobian of the projection (and of the bilinear map sampling), float64.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

if TYPE_CHECKING:  # pragma: no cover

    from seethrough_pgm.camera import Camera
    from seethrough_pgm.keypoints import Heatmaps
    from seethrough_pgm.objects import ObjectClass

__all__ = [
    "CandidateConfig",
    "Candidates",
    "generate_candidates",
    "propose_pairs",
    "refine_candidates",
    "heatmaps_from_peaks",
    "pair_index",
    "pair_problems",
    "reference_pair_fit",
    "solve_pairs",
]


# ====================================================================== data
@dataclass(frozen=True)
class CandidateConfig:
    """Hyper-parameters of candidate generation (defaults are the shipped pipeline's).

    Attributes
    ----------
    alpha1, alpha2 : float
        Weights of ``(s - 1)^2`` and ``|p|^2`` (paper: 1 and 1).
    n_starts : int
        Azimuth starts per pair (evenly spaced over 360 degrees).
    init_iters, refine_iters : int
        Levenberg-Marquardt iterations of the pair fit and of each refinement level.
    max_init_rms : float
        A pair minimum is kept only if the RMS of its two keypoints' residuals is below this
        (fraction of the image width).
    scale_range : (float, float)
        Minima with a scale outside this range are dropped (not clamped).
    distinct_m, distinct_deg : float
        Two minima of the same pair are the same if closer than both.
    blur : tuple of float
        Refinement levels: Gaussian blur sigma of the maps in map pixels (0 = raw maps).
    tau_u : float or None
        Keep candidates with ``L < tau_u``; ``None`` means ``K - 1.5`` (at least about two
        keypoints' worth of agreement beyond a bare pair's).
    merge_m, merge_deg : float
        Near-duplicates (closer than both) are merged, keeping the lower ``L``.
    max_candidates : int
        Cap per image and class (default 150; which ones: ``cap_explain_px`` and ``cap_rule``).
    max_peaks : int
        At most this many peaks per channel enter the pairs (the strongest).
    chunk : int
        Problems per batched solve (memory bound).
    refine_max_step : (float, float, float, float)
        Largest refinement step per iteration: translation (m), azimuth (degrees), scale,
        shape (standard deviations). Keeps the refinement local: maps are flat away from
        peaks, and unbounded Gauss-Newton steps jump onto neighbouring objects' keypoints.
    refine_radius : (float, float) or None
        The refinement is local: x and z stay within this many metres, theta within this many
        degrees of the pair fit (box-constrained LM). In dense rows of chairs the paper's L has
        better minima on "phantom" chairs assembled from neighbours' keypoints, and an unbounded
        refinement can walk there. ``None`` (default, the paper's): unbounded; on the synthetic
        test split a (0.25 m, 20 deg) box did not raise recall.
    pair_gate_m : float or None
        Skip a pair before solving when the floor distance between its two keypoints' rays
        (each met at its template height) exceeds the largest distance between those two
        keypoints in the model database by more than this (metres); ``None`` fits every pair,
        as the paper does. A speed gate: it only drops pairs two keypoints of one object cannot
        form (the slack covers height and scale errors of the ray intersection).
    depth_scales : tuple of float
        Depth hypotheses for pairs of *raised* keypoints (both template heights above
        ``floor_height_m``): two points at similar heights fix the depth only through the
        object's height, and the regulariser keeps the mean one. Every kept minimum of such a
        pair is re-solved with its scale locked at each factor times the free fit's (and the
        floor position started along the camera ray at the matching depth); the refinement
        keeps those scales locked, so each stays a distinct hypothesis along the ambiguity.
        ``()`` (the paper's): none; default 0.75-1.3 (procedural and real chairs' back heights
        differ from the template's by up to about +-30%). Pairs with a floor-contact keypoint
        (leg bottoms) need none: the ground plane pins their depth.
    depth_step_m : float or None
        Densify the depth hypotheses within the range of ``depth_scales`` so that neighbouring
        ones lie at most this far apart on the floor (default 0.12 m, under the 0.15 m a
        candidate may be off): a 5% scale step moves a chair's back top 0.25 m at 4 m but its
        seat 0.08 m. ``None``: ``depth_scales`` only.
    depth_max_hypotheses : int
        At most about this many depth hypotheses per pair minimum.
    vertical_pair_m : float or None
        Pairs whose two template keypoints are closer than this horizontally (one above the
        other: a seat corner and the leg below it) leave the azimuth free, so they start from
        ``vertical_starts`` azimuths instead of ``n_starts`` (default 0.1 m; ``None``: off).
    vertical_starts : int
        Azimuth starts of those pairs (rounded up to a multiple of ``n_starts``; 24: 15 degrees apart).
    keep_unrefined : bool
        Let the unrefined pair fits (their ``L`` evaluated on the maps) compete with the refined
        ones in the filter, merge and cap.
    floor_height_m : float
        Keypoints whose template height is at most this (metres) touch the floor.
    cap_explain_px : float or None
        How the cap chooses. ``None`` (the paper's): the lowest ``L``. A radius in image
        pixels (default 6, for the 320x240 synthetic images and maps of sigma 3-4 px):
        a candidate's *matched peaks* are the peaks within this radius of its projected
        keypoints (same type); candidates whose matched peaks are a strict subset of a
        better candidate's (shifted copies of a well-seen object, explaining nothing new)
        are ranked after all others, then the cap is filled by ``L``. Without it, objects
        showing few keypoints (high ``L``: few maps agree) lose every slot in crowded images.
    azimuth_offsets_deg : tuple of float
        Opt-in azimuth hypotheses (default ``()``: off) for pairs of raised keypoints at
        near-equal template heights (both above ``floor_height_m``, heights within
        ``azimuth_equal_height_m``: the two back-top or the two front seat corners). With the
        width free, such a pair's azimuth trades against the object's width (foreshortening),
        and ``alpha_2 |p|^2`` pulls the width to the mean, so the fitted azimuth can be off by
        tens of degrees. For two points at one height the rays fix the azimuth whatever the
        height (scaling about the camera keeps the segment's direction): every kept minimum
        and depth hypothesis of such a pair is re-solved with its azimuth locked at that
        geometric azimuth plus each offset (degrees; ``(0,)``: the geometric one only), started
        with both keypoints on their rays at the hypothesis's height and only the shape free
        in the pair fit; the refinement frees the translation and keeps the azimuth (and a
        depth hypothesis's scale) locked. Recall-oriented, more candidates and time: part of
        :meth:`high_recall` (recall 0.958 at a cap of 600, docs/candidates.md).
    azimuth_equal_height_m : float
        Template height difference (metres) below which a raised pair gets azimuth hypotheses.
    cap_rule : {"coverage", "explain"}
        With ``cap_explain_px``: ``"explain"`` ranks explained-away candidates last (above);
        ``"coverage"`` (default) ranks each candidate by its best rank among the candidates
        matching one of its peaks (0: the lowest-``L`` explanation of some peak), then by ``L``,
        so every peak gets its best few explanations before any peak gets many. A chair seen by
        two keypoints whose peaks a phantom (those two plus a neighbour's) explains better is
        ranked last by ``"explain"``; ``"coverage"`` keeps it once its peaks' ranks come up.
    threads : int
        torch threads during the solves (restored afterwards). The batches are many tiny
        systems: on a shared 2-core machine one thread was measured 16x faster than two.
    """

    alpha1: float = 1.0
    alpha2: float = 1.0
    n_starts: int = 8
    init_iters: int = 30
    refine_iters: int = 15
    max_init_rms: float = 0.03
    scale_range: tuple[float, float] = (0.5, 2.0)
    distinct_m: float = 0.10
    distinct_deg: float = 10.0
    blur: tuple[float, ...] = (1.0, 0.0)
    tau_u: float | None = None
    merge_m: float = 0.10
    merge_deg: float = 15.0
    max_candidates: int = 150
    max_peaks: int = 40
    chunk: int = 40000
    threads: int = 1
    pair_gate_m: float | None = 0.75
    refine_max_step: tuple[float, float, float, float] = (0.05, 5.0, 0.05, 0.25)
    refine_radius: tuple[float, float] | None = None
    depth_scales: tuple[float, ...] = (0.75, 0.85, 0.9, 0.95, 1.05, 1.1, 1.15, 1.3)
    floor_height_m: float = 0.1
    cap_explain_px: float | None = 6.0
    depth_step_m: float | None = 0.12
    depth_max_hypotheses: int = 24
    vertical_pair_m: float | None = 0.1
    vertical_starts: int = 24
    keep_unrefined: bool = False
    cap_rule: str = "coverage"
    azimuth_offsets_deg: tuple[float, ...] = ()
    azimuth_equal_height_m: float = 0.05

    def __post_init__(self) -> None:
        for f in ("alpha1", "alpha2", "max_init_rms", "distinct_m", "distinct_deg", "merge_m", "merge_deg"):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CandidateConfig.{f} must be finite and >= 0, got {v}")
        for f in ("n_starts", "max_candidates", "max_peaks", "chunk"):
            if int(getattr(self, f)) < 1:
                raise ValueError(f"CandidateConfig.{f} must be >= 1, got {getattr(self, f)}")
        lo, hi = self.scale_range
        if not 0 < lo < hi:
            raise ValueError(f"CandidateConfig.scale_range must be 0 < lo < hi, got {self.scale_range}")
        if self.cap_explain_px is not None and not (math.isfinite(self.cap_explain_px) and self.cap_explain_px > 0):
            raise ValueError(f"CandidateConfig.cap_explain_px must be finite and > 0 or None, got {self.cap_explain_px}")
        if self.cap_rule not in ("explain", "coverage"):
            raise ValueError(f"CandidateConfig.cap_rule must be 'explain' or 'coverage', got {self.cap_rule!r}")
        for f in ("depth_step_m", "vertical_pair_m"):
            v = getattr(self, f)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"CandidateConfig.{f} must be finite and > 0 or None, got {v}")
        for f in ("depth_max_hypotheses", "vertical_starts"):
            if int(getattr(self, f)) < 1:
                raise ValueError(f"CandidateConfig.{f} must be >= 1, got {getattr(self, f)}")
        for f in self.azimuth_offsets_deg:
            if not math.isfinite(f):
                raise ValueError(f"CandidateConfig.azimuth_offsets_deg must be finite, got {self.azimuth_offsets_deg}")
        if not (math.isfinite(self.azimuth_equal_height_m) and self.azimuth_equal_height_m >= 0):
            raise ValueError(f"CandidateConfig.azimuth_equal_height_m must be finite and >= 0, got {self.azimuth_equal_height_m}")
        for f in self.depth_scales:
            if not (math.isfinite(f) and f > 0):
                raise ValueError(f"CandidateConfig.depth_scales must be finite and > 0, got {self.depth_scales}")

    def tau(self, n_keypoints: int) -> float:
        """The ``tau_u`` in force for a class of ``n_keypoints``."""
        return float(self.tau_u) if self.tau_u is not None else n_keypoints - 1.5

    @classmethod
    def high_recall(cls, **changes: Any) -> CandidateConfig:
        """The recall-oriented setting: azimuth hypotheses (``azimuth_offsets_deg=(0,)``),
        ``tau_u=7.5``, ``keep_unrefined=True`` and a cap of 600 per image (``changes``
        override any field).

        With noise-free ground-truth visible keypoints of the synthetic test split it reaches
        candidate recall 0.958 (0.15 m, 15 degrees; 268 candidates per image on average) where
        the defaults reach 0.879 (90 per image), at 1.15x their time. The pipeline keeps the
        defaults: with the shipped keypoint network's maps these extra candidates cost
        precision (docs/candidates.md).
        """
        kw = {"azimuth_offsets_deg": (0.0,), "tau_u": 7.5, "keep_unrefined": True, "max_candidates": 600}
        kw.update(changes)
        return cls(**kw)

    #: Depth hypotheses of :meth:`all_sizes`: 0.6-1.45 of the free fit's scale (the defaults:
    #: 0.75-1.3), densified by ``depth_step_m`` as usual.
    ALL_SIZES_DEPTH_SCALES: ClassVar[tuple[float, ...]] = (0.6, 0.7, 0.8, 0.9, 1.1, 1.2, 1.3, 1.45)

    @classmethod
    def all_sizes(cls, **changes: Any) -> CandidateConfig:
        """Chairs of every size (about 0.7x-1.3x the procedural ones: children's chairs and
        stools to lounge chairs): a weak scale regulariser (``alpha1=0.1`` instead of 1) and
        depth hypotheses over 0.6-1.45 (:attr:`ALL_SIZES_DEPTH_SCALES`); ``changes`` override
        any field. Opt-in; the defaults are unchanged.

        Why: the pair fit's image residual is tiny in its units (pixels / width, squared: a
        3 px miss costs 1e-4), so ``alpha1 (s - 1)^2`` (0.09 at s = 0.7) decides the scale of a
        two-keypoint fit, which lands near 1 and misses the chair, or is dropped by
        ``max_init_rms``; raised pairs then look for it along depth hypotheses that reach only
        0.75x the (biased) free fit. ``benchmarks/chair_scale.py`` measures it
        (docs/candidates.md, "Chairs of every size").
        """
        kw: dict[str, Any] = {"alpha1": 0.1, "depth_scales": cls.ALL_SIZES_DEPTH_SCALES}
        kw.update(changes)
        return cls(**kw)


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

    def select(self, index: Any) -> Candidates:
        """Rows by integer index or boolean mask."""
        idx = np.arange(len(self))[index]
        return Candidates(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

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
        return Candidates(**out)

    def to_dict(self) -> dict:
        """JSON-ready lists, one key per field."""
        return {f.name: getattr(self, f.name).tolist() for f in fields(self)}

    def __repr__(self) -> str:
        cl = ", ".join(f"{c}: {int(np.sum(self.cls == c))}" for c in sorted(set(self.cls.tolist())))
        return f"Candidates(n={len(self)}{', ' + cl if cl else ''})"


# ====================================================================== helpers
def pair_index(counts: Sequence[int]) -> np.ndarray:
    """All pairs of peaks of different keypoint types.

    Parameters
    ----------
    counts : sequence of int
        Number of peaks per keypoint type.

    Returns
    -------
    ndarray [P, 2, 2] of int
        ``(type, peak)`` of both members, ``type_a < type_b``.

    >>> pair_index([2, 1, 0]).tolist()
    [[[0, 0], [1, 0]], [[0, 1], [1, 0]]]
    """
    counts = np.asarray(counts, dtype=np.int64)
    t = np.repeat(np.arange(len(counts)), counts)
    i = np.concatenate([np.arange(c) for c in counts]) if len(counts) else np.zeros(0, np.int64)
    a, b = np.triu_indices(len(t), k=1)
    keep = t[a] != t[b]
    a, b = a[keep], b[keep]
    return np.stack([np.stack([t[a], i[a]], -1), np.stack([t[b], i[b]], -1)], 1).astype(np.int64)


def heatmaps_from_peaks(
    peaks: Sequence[np.ndarray],
    channels: Sequence[str],
    image_size: tuple[int, int],
    sigma: float = 3.0,
    stride: int = 1,
    cls: str | None = None,
) -> Heatmaps:
    """Soft maps rendered from peak lists (max over peaks), e.g. for ground-truth studies.

    Parameters
    ----------
    peaks : sequence of ndarray [n_i, 2 or 3]
        One array of image points per channel (a third column, a score, scales the peak).
    channels : sequence of str
        Channel names.
    image_size : (W, H)
    sigma : float
        Gaussian sigma in image pixels.
    stride : int
        Map stride (the maps are ``ceil(H / stride) x ceil(W / stride)``).
    """
    from seethrough_pgm.keypoints import Heatmaps, keypoint_maps, stride_transform

    if len(peaks) != len(channels):
        raise ValueError(f"{len(peaks)} peak lists for {len(channels)} channels")
    W, H = (int(v) for v in image_size)
    h, w = -(-H // stride), -(-W // stride)
    scale, offset = stride_transform(stride, (W, H))
    maps = np.zeros((len(channels), h, w), np.float32)
    for c, pk in enumerate(peaks):
        pk = np.asarray(pk, dtype=np.float64)
        if pk.size == 0:
            continue
        pk = pk.reshape(-1, pk.shape[-1])[:, :3]
        xy = pk[:, :2] * np.asarray(scale) + np.asarray(offset)
        g = keypoint_maps(xy, (h, w), sigma * 0.5 * (scale[0] + scale[1]))
        if pk.shape[1] > 2:
            g = g * pk[:, 2, None, None].astype(np.float32)
        maps[c] = g.max(0)
    classes = (cls,) * len(channels) if cls else ()
    return Heatmaps(maps=maps, channels=tuple(channels), image_size=(W, H), stride=stride,
                    scale=scale, offset=offset, classes=classes)


# ====================================================================== torch core
class _Model:
    """Projection of template keypoints with analytic Jacobians (torch, batched)."""

    def __init__(self, template, camera: Camera, dtype) -> None:
        import torch

        self.torch = torch
        self.dtype = dtype
        self.mean = torch.tensor(np.array(template.mean_), dtype=dtype)  # [K,3]
        self.basis = torch.tensor(np.array(template.basis_), dtype=dtype)  # [k,K,3]
        self.k = int(template.n_components_)
        self.P = 4 + self.k
        self.Rc = torch.tensor(np.array(camera.R), dtype=dtype)
        self.tc = torch.tensor(np.array(camera.t), dtype=dtype)
        self.Kc = torch.tensor(np.array(camera.K), dtype=dtype)
        self.W = float(camera.width)

    def keypoints(self, params, idx=None):
        """Object-frame template keypoints ``[B,J,3]`` and basis ``[B,J,k,3]``."""
        torch = self.torch
        p = params[:, 4:]
        if idx is None:
            mean = self.mean[None]  # [1,K,3]
            basis = self.basis.permute(1, 0, 2)[None]  # [1,K,k,3]
        else:
            mean = self.mean[idx]  # [B,J,3]
            basis = self.basis.permute(1, 0, 2)[idx]  # [B,J,k,3]
        ko = mean + torch.einsum("bk,bjkc->bjc", p, basis.expand(p.shape[0], -1, -1, -1))
        return ko, basis

    def project(self, params, idx=None, jac: bool = True):
        """Pixels ``uv [B,J,2]``, camera depth ``[B,J]``, Jacobian ``[B,J,2,P]``, world points."""
        torch = self.torch
        B = params.shape[0]
        x, z, th, s = params[:, 0], params[:, 1], params[:, 2], params[:, 3]
        ko, basis = self.keypoints(params, idx)
        c, sn = torch.cos(th)[:, None], torch.sin(th)[:, None]
        so = s[:, None]
        k0, k1, k2 = ko[..., 0], ko[..., 1], ko[..., 2]
        rk0 = c * k0 + sn * k2  # R k
        rk2 = -sn * k0 + c * k2
        Xw = torch.stack([so * rk0 + x[:, None], so * k1, so * rk2 + z[:, None]], -1)
        Xc = Xw @ self.Rc.T + self.tc
        uvw = Xc @ self.Kc.T
        depth = uvw[..., 2]
        safe = torch.where(depth > 1e-6, depth, torch.ones_like(depth))
        uv = uvw[..., :2] / safe[..., None]
        if not jac:
            return uv, depth, None, Xw
        # d uv / d Xc = (K[:2] - uv K[2]) / w ; then @ Rc
        Kr = self.Kc[:2][None, None] - uv[..., None] * self.Kc[2][None, None, None]  # [B,J,2,3]
        duv_dXw = (Kr / safe[..., None, None]) @ self.Rc  # [B,J,2,3]
        J_ = params.shape[1]
        dX = torch.zeros(B, ko.shape[1], 3, self.P, dtype=self.dtype)
        dX[..., 0, 0] = 1.0
        dX[..., 2, 1] = 1.0
        dX[..., 0, 2] = so * (-sn * k0 + c * k2)
        dX[..., 2, 2] = so * (-c * k0 - sn * k2)
        dX[..., 0, 3] = rk0
        dX[..., 1, 3] = k1
        dX[..., 2, 3] = rk2
        if self.k:
            b0, b1, b2 = basis[..., 0], basis[..., 1], basis[..., 2]  # [B,J,k]
            cc, ss, s3 = c[..., None], sn[..., None], so[..., None]
            dX[..., 0, 4:] = s3 * (cc * b0 + ss * b2)
            dX[..., 1, 4:] = s3 * b1.expand(B, -1, -1)
            dX[..., 2, 4:] = s3 * (-ss * b0 + cc * b2)
        del J_
        return uv, depth, duv_dXw @ dX, Xw

    def reg(self, params, alpha1: float, alpha2: float):
        """Regulariser residuals ``[B, 1 + k]`` and their Jacobian ``[B, 1 + k, P]``."""
        torch = self.torch
        B = params.shape[0]
        r = torch.cat([math.sqrt(alpha1) * (params[:, 3:4] - 1.0), math.sqrt(alpha2) * params[:, 4:]], 1)
        J = torch.zeros(B, 1 + self.k, self.P, dtype=self.dtype)
        J[:, 0, 3] = math.sqrt(alpha1)
        if self.k:
            J[:, 1:, 4:] = math.sqrt(alpha2) * torch.eye(self.k, dtype=self.dtype)
        return r, J


class _threads:
    """Temporarily set torch's intra-op thread count."""

    def __init__(self, n: int) -> None:
        self.n = int(n)

    def __enter__(self):
        import torch

        self.old = torch.get_num_threads()
        if self.n != self.old:
            torch.set_num_threads(self.n)
        return self

    def __exit__(self, *exc) -> None:
        import torch

        if torch.get_num_threads() != self.old:
            torch.set_num_threads(self.old)


def _lm(fun, params, iters: int, lam0: float = 1e-2, max_step=None, bounds=None):
    """Batched Levenberg-Marquardt: ``fun(params) -> (r [B,R], J [B,R,P], valid [B])``.

    Marquardt damping ``J^T J + lam diag(J^T J)`` per problem; a step is taken only where the
    cost decreases, otherwise ``lam`` grows. ``max_step [P]`` (optional) bounds each
    parameter's step (the whole step is scaled down): on nearly flat maps a Gauss-Newton step
    is huge and can jump to another object's keypoints. ``bounds = (lo [B,P], hi [B,P])``
    (optional) keeps every iterate inside a box (projected steps). Returns
    ``(params, cost, valid)``.
    """
    torch = __import__("torch")
    r, J, valid = fun(params)
    cost = torch.where(valid, (r * r).sum(-1), torch.full_like(r[:, 0], math.inf))
    lam = torch.full_like(cost, lam0)
    P = params.shape[1]
    eye = torch.eye(P, dtype=params.dtype)
    for _ in range(iters):
        JtJ = J.transpose(1, 2) @ J
        g = (J.transpose(1, 2) @ r[..., None])[..., 0]
        A = JtJ + lam[:, None, None] * (torch.diag_embed(torch.diagonal(JtJ, dim1=1, dim2=2)) + 1e-6 * eye)
        step, info = torch.linalg.solve_ex(A, -g)
        ok = (info == 0) & torch.isfinite(step).all(-1)
        if max_step is not None:
            ratio = (step.abs() / max_step).amax(-1)
            step = step / torch.clamp(ratio, min=1.0)[:, None]
        newp = params + torch.where(ok[:, None], step, torch.zeros_like(step))
        if bounds is not None:
            newp = torch.minimum(torch.maximum(newp, bounds[0]), bounds[1])
        r2, J2, v2 = fun(newp)
        c2 = torch.where(v2, (r2 * r2).sum(-1), torch.full_like(cost, math.inf))
        better = ok & (c2 < cost)
        params = torch.where(better[:, None], newp, params)
        r = torch.where(better[:, None], r2, r)
        J = torch.where(better[:, None, None], J2, J)
        valid = torch.where(better, v2, valid)
        cost = torch.where(better, c2, cost)
        lam = torch.where(better, lam * 0.3, lam * 4.0).clamp(1e-7, 1e7)
    return params, cost, valid


def _bilinear(maps, scale, offset, uv, ch):
    """Sample ``maps [C,h,w]`` at image points ``uv [B,J,2]`` of channels ``ch [J]``.

    Returns values ``[B,J]`` and gradients with respect to image ``(u, v)``, ``[B,J,2]``; zero
    outside the map.
    """
    import torch

    C, h, w = maps.shape
    mx = uv[..., 0] * scale[0] + offset[0]
    my = uv[..., 1] * scale[1] + offset[1]
    fin = torch.isfinite(mx) & torch.isfinite(my)
    mx = torch.where(fin, mx, torch.full_like(mx, -10.0))
    my = torch.where(fin, my, torch.full_like(my, -10.0))
    x0f, y0f = torch.floor(mx), torch.floor(my)
    fx, fy = mx - x0f, my - y0f
    x0, y0 = x0f.long(), y0f.long()
    flat = maps.reshape(-1)
    chb = ch[None].expand_as(x0)

    def tap(yy, xx):
        ok = (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
        idx = (chb * h + yy.clamp(0, h - 1)) * w + xx.clamp(0, w - 1)
        return torch.where(ok, flat[idx], torch.zeros((), dtype=maps.dtype))

    v00, v01, v10, v11 = tap(y0, x0), tap(y0, x0 + 1), tap(y0 + 1, x0), tap(y0 + 1, x0 + 1)
    top = v00 * (1 - fx) + v01 * fx
    bot = v10 * (1 - fx) + v11 * fx
    val = top * (1 - fy) + bot * fy
    gx = ((v01 - v00) * (1 - fy) + (v11 - v10) * fy) * scale[0]
    gy = (bot - top) * scale[1]
    zero = torch.zeros((), dtype=maps.dtype)
    return torch.where(fin, val, zero), torch.stack([torch.where(fin, gx, zero), torch.where(fin, gy, zero)], -1)


def _blur(maps, sigma: float):
    import torch

    if sigma <= 0:
        return maps
    r = max(1, int(math.ceil(3 * sigma)))
    x = torch.arange(-r, r + 1, dtype=maps.dtype)
    g = torch.exp(-0.5 * (x / sigma) ** 2)
    g = g / g.sum()
    C = maps.shape[0]
    m = maps[None]
    m = torch.nn.functional.conv2d(torch.nn.functional.pad(m, (r, r, 0, 0)), g.view(1, 1, 1, -1).expand(C, 1, 1, -1), groups=C)
    m = torch.nn.functional.conv2d(torch.nn.functional.pad(m, (0, 0, r, r)), g.view(1, 1, -1, 1).expand(C, 1, -1, 1), groups=C)
    # renormalise so a unit Gaussian peak stays near 1 after blurring (keeps residual scale)
    peak0 = maps.amax(dim=(1, 2))
    peak1 = m[0].amax(dim=(1, 2))
    ratio = torch.where(peak1 > 0, peak0 / peak1.clamp_min(1e-12), torch.ones_like(peak1))
    return m[0] * ratio[:, None, None]


# ====================================================================== stage 1: pairs
def _class_peaks(obj: ObjectClass, peaks, heatmaps: Heatmaps | None, max_peaks: int) -> list[np.ndarray]:
    """Peak lists per class keypoint (image x, y, score), validated."""
    if isinstance(peaks, Mapping):
        lists = []
        for kn, ch in zip(obj.keypoint_names, obj.channels, strict=True):
            lists.append(peaks.get(kn, peaks.get(ch, np.zeros((0, 3)))))
    else:
        peaks = list(peaks)
        if heatmaps is not None and len(peaks) == len(heatmaps.channels):
            lists = []
            for ch in obj.channels:
                try:
                    i = heatmaps.index(ch, obj.name if heatmaps.classes else None)
                except KeyError:
                    lists.append(np.zeros((0, 3)))
                    continue
                lists.append(peaks[i])
        elif len(peaks) == obj.n_keypoints:
            lists = peaks
        else:
            raise ValueError(
                f"got {len(peaks)} peak lists; expected one per heatmap channel or one per "
                f"{obj.name} keypoint ({obj.n_keypoints}), or a dict keyed by keypoint name"
            )
    out = []
    for name, pk in zip(obj.keypoint_names, lists, strict=True):
        a = np.asarray(pk, dtype=np.float64)
        if a.size == 0:
            out.append(np.zeros((0, 4)))
            continue
        if a.ndim != 2 or a.shape[1] not in (2, 3):
            raise ValueError(f"peaks of {name!r} must have shape [n, 2] or [n, 3], got {a.shape}")
        if a.shape[1] == 2:
            a = np.concatenate([a, np.ones((len(a), 1))], 1)
        a = np.concatenate([a, np.arange(len(a), dtype=np.float64)[:, None]], 1)  # original index
        a = a[np.isfinite(a[:, :3]).all(1)]
        if len(a) > max_peaks:
            a = a[np.argsort(-a[:, 2], kind="stable")[:max_peaks]]
        out.append(a)
    return out


def pair_problems(
    obj: ObjectClass,
    camera: Camera,
    peaks: Sequence[np.ndarray] | Mapping[str, np.ndarray],
    config: CandidateConfig = CandidateConfig(),
    heatmaps: Heatmaps | None = None,
) -> dict[str, np.ndarray] | None:
    """The pair problems of stage 1 before solving (``None`` when there are none).

    Returns a dict: ``pairs [Np, 2, 2]`` (type, index in the truncated peak list), ``q [Np, 2,
    2]`` image points, ``kp [Np, 2]`` keypoint indices, ``starts [Np, S, 4 + k]`` initial
    parameters (one per azimuth start), ``peaks`` (all peaks, ``x, y, score, original index``)
    and ``flat_index [Np, 2]`` (rows of ``peaks``).
    """
    pk = _class_peaks(obj, peaks, heatmaps, config.max_peaks)
    pairs = pair_index([len(a) for a in pk])
    if len(pairs) == 0:
        return None
    S = int(config.n_starts)
    flat = np.concatenate(pk)  # [n_all, 4]: x, y, score, original index
    offs = np.concatenate([[0], np.cumsum([len(a) for a in pk])[:-1]]).astype(np.int64)
    fidx = offs[pairs[..., 0]] + pairs[..., 1]  # [Np, 2] rows of flat
    q = flat[fidx, :2]  # [Np,2,2]
    idx = pairs[:, :, 0]  # keypoint index per member

    # translation init: each keypoint's ray meets the plane at its template height
    rays = camera.rays(q)  # [Np,2,3]
    C = camera.center
    h = obj.template.mean_[idx, 1]  # [Np,2]
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (h - C[1]) / rays[..., 1]
    hit = np.isfinite(lam) & (lam > 0)
    Pw = C + lam[..., None] * rays  # [Np,2,3]
    # pairs one above the other (horizontally closer than vertical_pair_m in the template) leave
    # the azimuth free: they start from `mult` times as many azimuths
    mult = 1
    if config.vertical_pair_m is not None and config.vertical_starts > S:
        mult = -(-int(config.vertical_starts) // S)
    S = S * mult
    th0 = np.arange(S) * (2 * np.pi / S)
    c, s = np.cos(th0), np.sin(th0)
    kxz = obj.template.mean_[idx][..., [0, 2]]  # [Np,2,2]
    # R_y(theta) k in xz: (c kx + s kz, -s kx + c kz)
    rkx = c[None, None] * kxz[..., 0, None] + s[None, None] * kxz[..., 1, None]  # [Np,2,S]
    rkz = -s[None, None] * kxz[..., 0, None] + c[None, None] * kxz[..., 1, None]
    px = Pw[..., 0, None] - rkx
    pz = Pw[..., 2, None] - rkz
    wgt = hit[..., None].astype(float)
    n_hit = wgt.sum(1)  # [Np,1]
    with np.errstate(invalid="ignore", divide="ignore"):
        x0 = np.where(hit[..., None], px, 0).sum(1) / n_hit
        z0 = np.where(hit[..., None], pz, 0).sum(1) / n_hit
    ok_pair = n_hit[:, 0] > 0
    if config.pair_gate_m is not None:
        db = obj.models[:, :, [0, 2]]
        dmax = np.linalg.norm(db[:, :, None] - db[:, None], axis=-1).max(0)  # [K, K]
        d_obs = np.linalg.norm(Pw[:, 0, [0, 2]] - Pw[:, 1, [0, 2]], axis=-1)
        both = hit.all(1)
        ok_pair &= ~both | (d_obs <= dmax[idx[:, 0], idx[:, 1]] + config.pair_gate_m)
    if not ok_pair.any():
        return None
    pairs, q, idx, x0, z0 = pairs[ok_pair], q[ok_pair], idx[ok_pair], x0[ok_pair], z0[ok_pair]
    fidx = fidx[ok_pair]
    Np = len(pairs)
    active = np.broadcast_to(np.arange(S) % mult == 0, (Np, S)).copy()
    if mult > 1:
        kxz0 = obj.template.mean_[idx][..., [0, 2]]
        active |= (np.linalg.norm(kxz0[:, 0] - kxz0[:, 1], axis=-1) < config.vertical_pair_m)[:, None]

    params0 = np.zeros((Np, S, 4 + obj.n_shape))
    params0[..., 0] = x0
    params0[..., 1] = z0
    params0[..., 2] = th0[None]
    params0[..., 3] = 1.0
    return {"pairs": pairs, "flat_index": fidx, "peaks": flat, "q": q, "kp": idx, "starts": params0,
            "active": active}


def propose_pairs(
    obj: ObjectClass,
    camera: Camera,
    peaks: Sequence[np.ndarray] | Mapping[str, np.ndarray],
    config: CandidateConfig = CandidateConfig(),
    heatmaps: Heatmaps | None = None,
) -> Candidates:
    """Stage 1: fit ``L_init`` to every pair of peaks of different types, from several azimuths.

    Returns the distinct minima (``L`` is NaN); ``source`` records each seed pair. With
    ``config.depth_scales``, the depth hypotheses of raised pairs follow (scale locked), and
    with ``config.azimuth_offsets_deg`` the azimuth hypotheses (azimuth locked); ``locked``
    marks both, and :func:`refine_candidates` keeps them fixed.
    """
    import torch

    prob = pair_problems(obj, camera, peaks, config, heatmaps)
    if prob is None:
        return Candidates.empty(obj.name, obj.n_keypoints, obj.n_shape)
    pairs, fidx, flat, q, idx, params0 = (prob[k] for k in ("pairs", "flat_index", "peaks", "q", "kp", "starts"))
    Np, S = params0.shape[:2]
    model = _Model(obj.template, camera, torch.float64)
    act = prob["active"].reshape(-1)
    P_ = params0.reshape(Np * S, model.P).copy()
    cost = np.full(Np * S, np.inf)
    P_[act], cost[act] = solve_pairs(
        obj, camera, np.repeat(q, S, axis=0)[act], np.repeat(idx, S, axis=0)[act],
        P_[act], config, _model=model,
    )
    P_ = P_.reshape(Np, S, model.P)
    cost = cost.reshape(Np, S)
    good = _kept_fits(P_, cost, config)
    # distinct minima per pair: drop a start close to a better start of the same pair
    order = np.argsort(np.where(good, cost, np.inf), axis=1, kind="stable")
    Ps = np.take_along_axis(P_, order[..., None], 1)
    cs = np.take_along_axis(cost, order, 1)
    gs = np.take_along_axis(good, order, 1)
    dpos = np.linalg.norm(Ps[:, :, None, :2] - Ps[:, None, :, :2], axis=-1)
    per = 2 * np.pi / obj.azimuth_symmetry  # a two-fold table at theta and theta + pi is one minimum
    dth = np.abs(_wrap_period(Ps[:, :, None, 2] - Ps[:, None, :, 2], per))
    close = (dpos < config.distinct_m) & (dth < math.radians(config.distinct_deg))
    earlier = np.tril(np.ones((S, S), bool), k=-1)  # [j, i]: i < j
    dup = (close & earlier[None] & gs[:, None, :]).any(-1)
    keep = gs & ~dup
    pi, si = np.nonzero(keep)
    sel = Ps[pi, si]
    c_sel = cs[pi, si]
    locked = np.zeros(len(sel), bool)
    if config.depth_scales and len(sel):
        h_kp = obj.template.mean_[idx, 1]  # [Np, 2]
        raised = (h_kp > config.floor_height_m).all(1)[pi]
        hp = np.flatnonzero(raised)
        if len(hp):
            Cc = camera.center
            ff, rep = _depth_factors(config, h_kp[pi[hp]].mean(1) * sel[hp, 3],
                                     np.hypot(sel[hp, 0] - Cc[0], sel[hp, 1] - Cc[2]), Cc[1])
            F = rep  # [len(hp)] hypotheses per minimum
            base = np.repeat(sel[hp], F, 0)
            # start along the camera ray: the pair's mean height h becomes f h, so its floor
            # distance from the camera scales by (Hc - f h) / (Hc - h)
            hm = np.repeat(h_kp[pi[hp]].mean(1) * sel[hp, 3], F)
            with np.errstate(divide="ignore", invalid="ignore"):
                g = (Cc[1] - ff * hm) / (Cc[1] - hm)
            g = np.where(np.isfinite(g) & (g > 0), g, 1.0)
            st = base.copy()
            st[:, 0] = Cc[0] + g * (base[:, 0] - Cc[0])
            st[:, 1] = Cc[2] + g * (base[:, 1] - Cc[2])
            st[:, 3] = base[:, 3] * ff
            hq = np.repeat(q[pi[hp]], F, 0)
            hk = np.repeat(idx[pi[hp]], F, 0)
            lk = np.zeros((len(st), model.P), bool)
            lk[:, 3] = True  # the scale
            P2, c2 = solve_pairs(obj, camera, hq, hk, st, config, _model=model, lock=lk)
            g2 = _kept_fits(P2, c2, config)
            sel = np.concatenate([sel, P2[g2]])
            c_sel = np.concatenate([c_sel, c2[g2]])
            pi = np.concatenate([pi, np.repeat(pi[hp], F)[g2]])
            locked = np.concatenate([locked, np.ones(int(g2.sum()), bool)])
    theta_locked = np.zeros(len(sel), bool)
    if config.azimuth_offsets_deg and len(sel):
        sel, c_sel, pi, locked, theta_locked = _azimuth_hypotheses(
            obj, camera, config, model, q, idx, sel, c_sel, pi, locked)
    src = pairs[pi].copy()
    src[..., 1] = flat[fidx[pi], 3].astype(np.int64)  # index in the caller's peak list
    return _make(obj, model, sel, L=np.full(len(sel), np.nan), L_init=c_sel, source=src,
                 locked=np.stack([locked, theta_locked], 1))


def _kept_fits(P: np.ndarray, cost: np.ndarray, config: CandidateConfig) -> np.ndarray:
    """Pair fits ``P [..., 4 + k]`` (cost ``L_init``) worth keeping: the RMS of the two
    keypoints' residuals (the data part of the cost, fraction of the image width) below
    ``max_init_rms`` and the scale inside ``scale_range`` (dropped, never clamped)."""
    reg = config.alpha1 * (P[..., 3] - 1) ** 2 + config.alpha2 * (P[..., 4:] ** 2).sum(-1)
    rms = np.sqrt(np.maximum(cost - reg, 0) / 2)
    lo, hi = config.scale_range
    return np.isfinite(cost) & (rms < config.max_init_rms) & (P[..., 3] > lo) & (P[..., 3] < hi)


def _geometric_azimuth(obj: ObjectClass, camera: Camera, q: np.ndarray, kp: np.ndarray, height: np.ndarray):
    """Azimuth that puts template keypoints ``kp [N, 2]`` (at one height) on the floor-plane
    points where their rays ``q [N, 2, 2]`` meet the plane ``y = height [N]``; also those points
    ``[N, 2, 3]`` and a ``[N]`` mask of rays that meet it in front of the camera.

    The object's rotation ``R_y(theta)`` turns the object-frame segment ``k_v - k_u`` (angle
    ``phi_o = atan2(dz, dx)``) into the world one (``phi_o - theta``), so ``theta = phi_o - phi_w``.
    For two points at one height ``phi_w`` does not depend on the height."""
    rays = camera.rays(q)  # [N, 2, 3]
    C = camera.center
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (height[:, None] - C[1]) / rays[..., 1]
    ok = (np.isfinite(lam) & (lam > 0)).all(1)
    Pw = C + np.where(np.isfinite(lam), lam, 0.0)[..., None] * rays
    dw = Pw[:, 1] - Pw[:, 0]
    ko = obj.template.mean_[kp]  # [N, 2, 3]
    do = ko[:, 1] - ko[:, 0]
    th = np.arctan2(do[:, 2], do[:, 0]) - np.arctan2(dw[:, 2], dw[:, 0])
    return _wrap(th), Pw, ok


def _azimuth_hypotheses(obj, camera, config, model, q, idx, sel, c_sel, pi, locked):
    """Append azimuth-locked re-solves (``config.azimuth_offsets_deg``) of every minimum and
    depth hypothesis of a raised pair at near-equal template heights."""
    h_kp = obj.template.mean_[idx, 1]  # [Np, 2]
    eq = (h_kp > config.floor_height_m).all(1) & (np.abs(h_kp[:, 0] - h_kp[:, 1]) <= config.azimuth_equal_height_m)
    rows = np.flatnonzero(eq[pi])
    theta_locked = np.zeros(len(sel), bool)
    if not len(rows):
        return sel, c_sel, pi, locked, theta_locked
    s_row = sel[rows, 3]
    hm = h_kp[pi[rows]].mean(1)
    th_g, Pw, ok = _geometric_azimuth(obj, camera, q[pi[rows]], idx[pi[rows]], s_row * hm)
    rows, s_row, th_g, Pw = rows[ok], s_row[ok], th_g[ok], Pw[ok]
    off = np.radians(np.unique(np.asarray(config.azimuth_offsets_deg, dtype=np.float64)))
    F = len(off)
    th = _wrap(np.repeat(th_g, F) + np.tile(off, len(rows)))
    r = np.repeat(rows, F)
    s_r = np.repeat(s_row, F)
    # start: the template (p = 0, scale kept) with the pair's midpoint on the rays' midpoint
    kmid = obj.template.mean_[idx[pi[r]]].mean(1)  # [n, 3]
    Pmid = np.repeat(Pw.mean(1), F, 0)
    c, sn = np.cos(th), np.sin(th)
    st = np.zeros_like(sel[r])
    st[:, 0] = Pmid[:, 0] - s_r * (c * kmid[:, 0] + sn * kmid[:, 2])
    st[:, 1] = Pmid[:, 2] - s_r * (-sn * kmid[:, 0] + c * kmid[:, 2])
    st[:, 2] = th
    st[:, 3] = s_r
    # the start already puts both keypoints on their rays at the hypothesised height: only the
    # shape moves (a free translation would trade the width against depth again, the image
    # residual weighing little against alpha_2 |p|^2); the refinement then frees x, z
    lk = np.zeros((len(st), model.P), bool)
    lk[:, :4] = True
    P2, c2 = solve_pairs(obj, camera, q[pi[r]], idx[pi[r]], st, config, _model=model, lock=lk)
    g2 = _kept_fits(P2, c2, config)
    n2 = int(g2.sum())
    return (np.concatenate([sel, P2[g2]]), np.concatenate([c_sel, c2[g2]]), np.concatenate([pi, pi[r][g2]]),
            np.concatenate([locked, locked[r][g2]]), np.concatenate([theta_locked, np.ones(n2, bool)]))


def _depth_factors(config: CandidateConfig, h: np.ndarray, dist: np.ndarray, cam_h: float):
    """Scale factors of the depth hypotheses: ``(factors [sum(n)], n [M])`` for ``M`` minima
    whose pairs sit at mean height ``h`` (m) and floor distance ``dist`` (m) from a camera at
    height ``cam_h``.

    ``config.depth_scales`` always; with ``config.depth_step_m``, more factors within their range
    so that neighbouring hypotheses lie at most that far apart on the floor (scaling the object
    by ``df`` moves it ``dist h df / |cam_h - h|`` along the ray: 5% is 0.25 m at 4 m for a
    chair's back top, 0.08 m for its seat).
    """
    f0 = np.unique(np.asarray(config.depth_scales, dtype=np.float64))
    M = len(h)
    if config.depth_step_m is None or len(f0) < 2:
        return np.tile(f0, M), np.full(M, len(f0), np.int64)
    lo, hi = float(f0[0]), float(f0[-1])
    with np.errstate(divide="ignore", invalid="ignore"):
        df = config.depth_step_m * np.abs(cam_h - h) / (dist * h)
    df = np.where(np.isfinite(df) & (df > 0), df, np.inf)
    # at most depth_max_hypotheses per minimum, whatever the geometry
    n = np.clip(np.ceil((hi - lo) / np.maximum(df, 1e-6)).astype(np.int64) + 1, len(f0),
                max(config.depth_max_hypotheses - len(f0), len(f0)))
    if M == 0:
        return np.zeros(0), np.zeros(0, np.int64)
    # one factor grid per distinct count (a handful), gathered per minimum
    u, inv = np.unique(np.where(n <= len(f0), 0, n), return_inverse=True)  # 0: the given factors
    grids = []
    for v in u.tolist():
        g = np.union1d(f0, np.linspace(lo, hi, v)) if v else f0
        grids.append(g[np.abs(g - 1.0) > 1e-9] if v else g)  # 1.0 is the free fit itself
    lens = np.array([len(g) for g in grids], np.int64)
    pad = np.full((len(u), int(lens.max())), np.nan)
    for i, g in enumerate(grids):
        pad[i, : len(g)] = g
    rows = pad[inv.ravel()]  # [M, longest], row-major: the minima's factors one after another
    return rows[~np.isnan(rows)], lens[inv.ravel()]


def solve_pairs(
    obj: ObjectClass,
    camera: Camera,
    q: np.ndarray,
    kp: np.ndarray,
    starts: np.ndarray,
    config: CandidateConfig = CandidateConfig(),
    _model: Any = None,
    *,
    lock: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve many pair problems ``L_init`` at once (batched Levenberg-Marquardt in torch).

    Parameters
    ----------
    q : ndarray [N, 2, 2]
        Image points (pixels) of each problem's two keypoints.
    kp : ndarray [N, 2] of int
        Their keypoint indices in the class.
    starts : ndarray [N, 4 + k]
        Initial ``(x, z, theta, s, p...)``.
    lock : ndarray [N, 4 + k] of bool, optional
        Parameters that stay at their start (the scale of depth hypotheses, the pose of
        azimuth hypotheses).

    Returns
    -------
    params : ndarray [N, 4 + k]
    cost : ndarray [N]
        ``L_init`` at the solution; inf where a keypoint ends behind the camera.
    """
    import torch

    dtype = torch.float64
    model = _model or _Model(obj.template, camera, dtype)
    q_t = torch.as_tensor(np.asarray(q, dtype=np.float64))
    idx_t = torch.as_tensor(np.asarray(kp, dtype=np.int64))
    p0 = torch.as_tensor(np.asarray(starts, dtype=np.float64))
    free_t = _free_mask(len(p0), model.P, lock)
    W = model.W
    a1, a2 = config.alpha1, config.alpha2
    out_p, out_c = [], []
    for lo in range(0, len(p0), config.chunk):
        sl = slice(lo, lo + config.chunk)
        qq, ii, fr = q_t[sl], idx_t[sl], free_t[sl]

        def fun(params, qq=qq, ii=ii, fr=fr):
            uv, depth, J, _ = model.project(params, ii)
            r = ((uv - qq) / W).reshape(len(params), 4)
            Jr = (J / W).reshape(len(params), 4, model.P)
            rr, Jg = model.reg(params, a1, a2)
            valid = (depth > 1e-3).all(-1)
            return torch.cat([r, rr], 1), torch.cat([Jr, Jg], 1) * fr[:, None, :], valid

        with _threads(config.threads):
            p_opt, cost, valid = _lm(fun, p0[sl], config.init_iters)
        out_p.append(p_opt)
        out_c.append(torch.where(valid, cost, torch.full_like(cost, math.inf)))
    if not out_p:
        return np.zeros((0, model.P)), np.zeros(0)
    return torch.cat(out_p).numpy(), torch.cat(out_c).numpy()


def _free_mask(n: int, P: int, lock=None):
    """``[n, P]`` multiplier of Jacobian columns: 0 on every parameter marked in ``lock [n, P]``
    (the LM then cannot move it)."""
    import torch

    free = torch.ones(n, P, dtype=torch.float64)
    if lock is not None:
        lk = np.asarray(lock, dtype=bool)
        if lk.shape != (n, P):
            raise ValueError(f"lock has shape {lk.shape}, expected {(n, P)}")
        free[torch.as_tensor(lk)] = 0.0
    return free


def reference_pair_fit(
    obj: ObjectClass,
    camera: Camera,
    q: np.ndarray,
    kp: Sequence[int],
    start: np.ndarray,
    config: CandidateConfig = CandidateConfig(),
) -> tuple[np.ndarray, float]:
    """One pair's ``L_init`` solved by ``scipy.optimize.least_squares`` (the slow reference).

    Parameters
    ----------
    q : ndarray [2, 2]
        The two image points (pixels).
    kp : (int, int)
        Their keypoint indices in the class.
    start : ndarray [4 + k]
        Initial ``(x, z, theta, s, p...)``.

    Returns
    -------
    params : ndarray [4 + k]
    cost : float
        ``L_init`` at the solution.
    """
    from scipy.optimize import least_squares

    from seethrough_pgm.geometry import object_to_world

    tpl = obj.template
    kp = list(kp)
    q = np.asarray(q, dtype=np.float64)
    W = float(camera.width)
    a1, a2 = math.sqrt(config.alpha1), math.sqrt(config.alpha2)

    def res(v):
        k3 = tpl.inverse_transform(v[4:])[kp]
        uv = camera.project(object_to_world(k3, v[0], v[1], v[2], v[3]))
        r = ((uv - q) / W).ravel()
        r = np.where(np.isfinite(r), r, 10.0)
        return np.concatenate([r, [a1 * (v[3] - 1.0)], a2 * v[4:]])

    sol = least_squares(res, np.asarray(start, dtype=np.float64), method="lm", xtol=1e-10, ftol=1e-10)
    return sol.x, float(np.sum(sol.fun**2))


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _wrap_period(a, period: float):
    """Angles wrapped to ``[-period/2, period/2)``."""
    return (np.asarray(a) + period / 2) % period - period / 2


def _make(obj, model, params: np.ndarray, L, L_init, source, locked=None) -> Candidates:
    import torch

    n = len(params)
    if n == 0:
        return Candidates.empty(obj.name, obj.n_keypoints, obj.n_shape)
    uv, depth, _, Xw = model.project(torch.as_tensor(params, dtype=model.dtype), None, jac=False)
    uv = uv.numpy()
    uv[depth.numpy() <= 1e-6] = np.nan
    return Candidates(
        cls=np.full(n, obj.name), x=params[:, 0], z=params[:, 1], theta=_wrap(params[:, 2]),
        scale=params[:, 3], p=params[:, 4:], keypoints_2d=uv, keypoints_3d=Xw.numpy(),
        L=L, L_init=L_init, source=source, locked=locked,
    )


# ====================================================================== stage 2: refinement
def _check_heatmaps(obj: ObjectClass, heatmaps: Heatmaps):
    from seethrough_pgm.keypoints import Heatmaps

    if not isinstance(heatmaps, Heatmaps):
        raise TypeError(f"heatmaps must be a Heatmaps object, got {type(heatmaps).__name__}")
    ch = []
    for name in obj.channels:
        try:
            ch.append(heatmaps.index(name, obj.name if heatmaps.classes else None))
        except KeyError:
            raise ValueError(
                f"heatmaps have no channel {name!r} for class {obj.name!r}; channels: {heatmaps.channels}"
            ) from None
    maps = heatmaps.maps[ch]
    bad = ~np.isfinite(maps).all(axis=(1, 2))
    if bad.any():
        raise ValueError(f"heatmaps contain NaN or inf in channel(s) {[obj.channels[i] for i in np.flatnonzero(bad)]}")
    return maps


def _prior_arrays(priors: Mapping[str, Any], fixed: Candidates | None, obj: ObjectClass):
    """Per-fixed-object GMM arrays (torch) for the max-mixture term, or None."""
    import torch

    if fixed is None or len(fixed) == 0:
        return None
    # fixed objects of a class without a prior relative to obj have no term (no factor)
    fixed = fixed.select(np.isin(fixed.cls, list(priors)))
    if len(fixed) == 0:
        return None
    classes = sorted(set(fixed.cls.tolist()))
    comp = {c: priors[c].max_mixture_arrays() for c in classes}
    nk = max(len(v["mean"]) for v in comp.values())

    def stack(key, fill):
        rows = []
        for c in fixed.cls.tolist():
            a = comp[c][key]
            padw = [(0, nk - len(a))] + [(0, 0)] * (a.ndim - 1)
            rows.append(np.pad(a, padw, constant_values=fill))
        return torch.as_tensor(np.stack(rows), dtype=torch.float64)

    return {
        "mean": stack("mean", 0.0),  # [F,nk,3]
        "chol": stack("prec_chol", 0.0),  # [F,nk,3,3]
        "logc": stack("log_const", -np.inf),  # [F,nk]  log w_k + log eta_k
        "rmax": torch.as_tensor([priors[c].max_distance for c in fixed.cls.tolist()], dtype=torch.float64),
        "pose": torch.as_tensor(np.stack([fixed.x, fixed.z, fixed.theta], -1), dtype=torch.float64),
    }


def refine_candidates(
    obj: ObjectClass,
    camera: Camera,
    heatmaps: Heatmaps,
    candidates: Candidates,
    config: CandidateConfig = CandidateConfig(),
    *,
    fixed: Candidates | None = None,
    priors: Mapping[str, Any] | None = None,
    beta: float = 1.0,
    filter: bool = True,
    peaks: Sequence[np.ndarray] | None = None,
) -> Candidates:
    """Stage 2: refine candidates against the soft maps with the paper's ``L``.

    Parameters the candidates mark in ``locked`` (scale, azimuth) stay where they are.

    Parameters
    ----------
    obj : ObjectClass
    camera : Camera
    heatmaps : Heatmaps
        Maps with a channel for each of ``obj.channels``.
    candidates : Candidates
        Starting points (of class ``obj``), e.g. from :func:`propose_pairs`.
    config : CandidateConfig
    fixed : Candidates, optional
        Already selected objects, held fixed (paper: "Refined object fitting"). For every fixed
        object within the prior's ``max_distance`` of a candidate, the max-mixture term
        ``beta * 1/2 (delta - mu_k*)^T Sigma_k*^-1 (delta - mu_k*)`` is added to ``L_reg``,
        where ``delta`` is the fixed object's relative pose (dx, dz, dtheta) in the
        candidate's frame and ``k*`` the component minimising the max-mixture NLL, re-chosen
        every iteration. The reported ``L`` includes the term (without its constant).
    priors : mapping str -> PairPrior, optional
        Pair priors with ``obj`` as the frame, keyed by the fixed object's class; default
        ``obj.pair_priors``. Fixed objects of a class without a prior get no term.
    beta : float
        Weight of the prior term.
    filter : bool
        Apply ``L < tau_u``, near-duplicate merging and the cap; otherwise return every
        refined candidate in input order.
    peaks : sequence of ndarray, optional
        Peaks per class keypoint (image x, y, ...), for the cap's ranking by peak coverage
        (``config.cap_explain_px``, ``config.cap_rule``); without them the cap keeps the
        lowest ``L``.
    """
    import torch

    maps_np = _check_heatmaps(obj, heatmaps)
    n = len(candidates)
    if n == 0:
        return Candidates.empty(obj.name, obj.n_keypoints, obj.n_shape)
    if candidates.p.shape[1] < obj.n_shape or np.any(candidates.cls != obj.name):
        raise ValueError(f"refine_candidates needs candidates of class {obj.name!r} with {obj.n_shape} shape parameters")
    dtype = torch.float64
    model = _Model(obj.template, camera, dtype)
    K = obj.n_keypoints
    maps0 = torch.tensor(np.array(maps_np), dtype=dtype)
    ch = torch.arange(K)
    sc, of = heatmaps.scale, heatmaps.offset
    a1, a2 = config.alpha1, config.alpha2
    pr = _prior_arrays(priors if priors is not None else obj.pair_priors, fixed, obj)
    sqb = math.sqrt(max(float(beta), 0.0) / 2.0)

    def prior_terms(params):
        """Residuals [B, F*3] and Jacobian [B, F*3, P] of the max-mixture term."""
        B = params.shape[0]
        F = pr["pose"].shape[0]
        xc, zc, tc = params[:, 0:1], params[:, 1:2], params[:, 2:3]
        dx = pr["pose"][None, :, 0] - xc
        dz = pr["pose"][None, :, 1] - zc
        c, s = torch.cos(tc), torch.sin(tc)
        ex = c * dx - s * dz  # fixed object in the candidate's frame (R_y(theta)^T d)
        ez = s * dx + c * dz
        et = pr["pose"][None, :, 2] - tc
        d = torch.stack([ex, ez, et], -1)  # [B,F,3]
        diff = d[:, :, None, :] - pr["mean"][None]  # [B,F,nk,3]
        diff[..., 2] = torch.remainder(diff[..., 2] + math.pi, 2 * math.pi) - math.pi
        y = torch.einsum("bfkc,fkcd->bfkd", diff, pr["chol"])  # (delta - mu)^T U
        nll = 0.5 * (y * y).sum(-1) - pr["logc"][None]
        kstar = torch.argmin(nll, dim=-1)  # [B,F]
        ysel = torch.gather(y, 2, kstar[..., None, None].expand(-1, -1, 1, 3))[:, :, 0]  # [B,F,3]
        U = pr["chol"][torch.arange(F)[None].expand(B, -1), kstar]  # [B,F,3,3]
        near = (torch.sqrt(dx * dx + dz * dz) < pr["rmax"][None]).to(dtype)
        r = sqb * ysel * near[..., None]
        # d delta / d (x, z, theta) of the candidate
        Dd = torch.zeros(B, F, 3, model.P, dtype=dtype)
        Dd[..., 0, 0], Dd[..., 0, 1], Dd[..., 0, 2] = -c, s, -ez
        Dd[..., 1, 0], Dd[..., 1, 1], Dd[..., 1, 2] = -s, -c, ex
        Dd[..., 2, 2] = -1.0
        Jr = sqb * near[..., None, None] * torch.einsum("bfcd,bfcp->bfdp", U, Dd)
        return r.reshape(B, F * 3), Jr.reshape(B, F * 3, model.P)

    locks = candidates.locked
    lk = np.zeros((n, model.P), bool)
    lk[:, 3], lk[:, 2] = locks[:, 0], locks[:, 1]  # scale, azimuth
    free_all = _free_mask(n, model.P, lk)

    def make_fun(maps, fr=None):
        def fun(params):
            uv, depth, J, _ = model.project(params, None)
            val, g = _bilinear(maps, sc, of, uv, ch)
            front = depth > 1e-6
            val = torch.where(front, val, torch.zeros_like(val))
            g = torch.where(front[..., None], g, torch.zeros_like(g))
            r = 1.0 - val
            Jm = -(g[..., None, :] @ J)[..., 0, :]  # [B,K,P]
            rr, Jg = model.reg(params, a1, a2)
            parts_r, parts_J = [r, rr], [Jm, Jg]
            if pr is not None:
                r3, J3 = prior_terms(params)
                parts_r.append(r3)
                parts_J.append(J3)
            valid = torch.isfinite(params).all(-1) & (params[:, 3] > 0)
            Jall = torch.cat(parts_J, 1)
            if fr is not None:
                Jall = Jall * fr[:, None, :]
            return torch.cat(parts_r, 1), Jall, valid

        return fun

    params = np.concatenate(
        [candidates.poses, candidates.p[:, : obj.n_shape]], 1
    )
    p_all = torch.as_tensor(params, dtype=dtype)
    levels = [_blur(maps0, float(b)) for b in config.blur] or [maps0]
    ms = config.refine_max_step
    max_step = torch.tensor([ms[0], ms[0], math.radians(ms[1]), ms[2]] + [ms[3]] * obj.n_shape, dtype=dtype)
    outs = []
    for lo in range(0, n, config.chunk):
        p = p_all[lo : lo + config.chunk]
        bounds = None
        if config.refine_radius is not None:
            rm, rd = config.refine_radius
            w = torch.full((model.P,), math.inf, dtype=dtype)
            w[0] = w[1] = rm
            w[2] = math.radians(rd)
            bounds = (p - w, p + w)
        with _threads(config.threads):
            fr = free_all[lo : lo + config.chunk]
            for m in levels:
                p, _, _ = _lm(make_fun(m, fr), p, config.refine_iters, max_step=max_step, bounds=bounds)
        outs.append(p)
    p = torch.cat(outs)
    r, _, valid = make_fun(maps0)(p)
    L = torch.where(valid, (r * r).sum(-1), torch.full_like(r[:, 0], math.inf)).numpy()
    P_ = p.numpy()
    L_init, source = candidates.L_init, candidates.source
    if filter and config.keep_unrefined:
        # the unrefined pair fits compete too: in crowded images the refinement of a chair seen
        # by few keypoints can walk onto a neighbour's peaks, losing its only good hypothesis
        r0, _, v0 = make_fun(maps0)(p_all)
        L0 = torch.where(v0, (r0 * r0).sum(-1), torch.full_like(r0[:, 0], math.inf)).numpy()
        P_ = np.concatenate([P_, params])
        L = np.concatenate([L, L0])
        L_init = np.concatenate([L_init, L_init])
        source = np.concatenate([source, source])
        locks = np.concatenate([locks, locks])
    res = _make(obj, model, P_, L=L, L_init=L_init, source=source, locked=locks)
    if not filter:
        return res
    ok = np.isfinite(L) & (L < config.tau(K))
    ok &= (P_[:, 3] > config.scale_range[0]) & (P_[:, 3] < config.scale_range[1])
    res = res.select(ok)
    return _merge(res, config, obj.azimuth_symmetry, peaks if config.cap_explain_px is not None else None)


def _matched_peaks(uv: np.ndarray, peaks: Sequence[np.ndarray], radius: float) -> np.ndarray:
    """``[n, K]`` int: for each candidate (rows of ``uv [n, K, 2]``) and keypoint, the flat index
    of the nearest peak of that type within ``radius`` px, or -1."""
    n, K = uv.shape[:2]
    M = np.full((n, K), -1, np.int64)
    off = 0
    for k in range(K):
        pk = np.asarray(peaks[k], dtype=np.float64).reshape(-1, np.shape(peaks[k])[-1] if np.size(peaks[k]) else 2)
        if len(pk):
            d = np.linalg.norm(uv[:, k, None, :] - pk[None, :, :2], axis=-1)  # [n, m]
            d = np.where(np.isfinite(d), d, np.inf)
            j = np.argmin(d, 1)
            M[:, k] = np.where(d[np.arange(n), j] < radius, off + j, -1)
            off += len(pk)
    return M


def _coverage_rank(uv: np.ndarray, peaks: Sequence[np.ndarray], radius: float) -> np.ndarray:
    """``[n]`` int: for candidates best ``L`` first, the best rank a candidate has among the
    candidates matching one of its peaks (0: the best explanation of some peak). Filling the
    cap by this rank, then ``L``, gives every peak its best few explanations before any peak
    gets many."""
    M = _matched_peaks(uv, peaks, radius)
    n = len(M)
    m = M >= 0
    if not m.any():
        return np.zeros(n, np.int64)
    rows, cols = np.nonzero(m)
    ids = M[rows, cols]
    # rank of each (candidate, peak) among that peak's candidates: rows are sorted by L already
    o = np.lexsort((rows, ids))
    ids_o, rows_o = ids[o], rows[o]
    first = np.r_[0, np.flatnonzero(np.diff(ids_o)) + 1]
    start = np.repeat(first, np.diff(np.r_[first, len(ids_o)]))
    rk = np.arange(len(ids_o)) - start
    best = np.full(n, np.iinfo(np.int64).max // 2, np.int64)
    np.minimum.at(best, rows_o, rk)
    return best


def _explained_away(uv: np.ndarray, peaks: Sequence[np.ndarray], radius: float) -> np.ndarray:
    """``[n]`` bool: candidates (rows of ``uv [n, K, 2]``, best ``L`` first) whose matched
    peaks (keypoint ``k`` within ``radius`` px of a peak of type ``k``) are a strict subset of
    an earlier candidate's."""
    n = len(uv)
    M = _matched_peaks(uv, peaks, radius)
    m = M >= 0
    cnt = m.sum(1)
    # sub[j, i]: every peak j matches, i matches too
    sub = (~m[:, None, :] | (M[:, None, :] == M[None, :, :])).all(-1)
    strict = sub & (cnt[:, None] < cnt[None, :]) & np.tril(np.ones((n, n), bool), k=-1)
    return strict.any(1)


def _merge(c: Candidates, config: CandidateConfig, symmetry: int = 1, peaks=None) -> Candidates:
    """Greedy near-duplicate merging by ``L`` with the per-image cap.

    Azimuths are compared modulo ``2 pi / symmetry`` (the class's rotational symmetry). With
    ``peaks`` (per keypoint, image x, y...) the cap ranks explained-away candidates last."""
    if len(c) == 0:
        return c
    order = np.argsort(c.L, kind="stable")
    x, z, th = c.x[order], c.z[order], c.theta[order]
    alive = np.ones(len(order), bool)
    keep = []
    rad = math.radians(config.merge_deg)
    limit = len(order) if peaks is not None else config.max_candidates
    while alive.any() and len(keep) < limit:
        i = int(np.argmax(alive))
        keep.append(i)
        close = (np.hypot(x - x[i], z - z[i]) < config.merge_m) & (
            np.abs(_wrap_period(th - th[i], 2 * np.pi / symmetry)) < rad
        )
        alive &= ~close
        alive[i] = False
    keep = order[np.asarray(keep, dtype=np.int64)]  # survivors, best L first
    if peaks is not None and len(keep) > config.max_candidates:
        if config.cap_rule == "coverage":
            rk = _coverage_rank(c.keypoints_2d[keep], peaks, float(config.cap_explain_px))
            pos = np.argsort(rk, kind="stable")[: config.max_candidates]
        else:
            dom = _explained_away(c.keypoints_2d[keep], peaks, float(config.cap_explain_px))
            pos = np.concatenate([np.flatnonzero(~dom), np.flatnonzero(dom)])[: config.max_candidates]
        keep = keep[np.sort(pos)]
    return c.select(keep)


# ====================================================================== entry point
def generate_candidates(
    obj: ObjectClass,
    camera: Camera,
    peaks: Sequence[np.ndarray] | Mapping[str, np.ndarray],
    heatmaps: Heatmaps | None = None,
    config: CandidateConfig = CandidateConfig(),
    *,
    sigma: float = 3.0,
) -> Candidates:
    """Candidates of class ``obj`` in one image: pair proposals, refinement, filter, merge, cap.

    Parameters
    ----------
    obj : ObjectClass
        The class (template, keypoint names, detector channels).
    camera : Camera
        The image's camera.
    peaks : sequence of ndarray [n_i, 3] or mapping name -> ndarray
        Detected keypoints ``(x, y, score)`` in image pixels: as returned by
        :func:`seethrough_pgm.keypoints.peaks` (one list per heatmap channel), one list per
        class keypoint, or a dict keyed by keypoint name. Ungrouped: nothing says which object
        a peak came from.
    heatmaps : Heatmaps, optional
        Soft maps for the refinement. Default: rendered from ``peaks`` with ``sigma`` pixels.
    config : CandidateConfig
    sigma : float
        Gaussian sigma (image pixels) of maps rendered from peaks.

    Returns
    -------
    Candidates
        At most ``config.max_candidates``, sorted by ``L`` (best first). No keypoints, a single
        keypoint type, or a camera whose rays miss the floor give an empty result.
    """
    if heatmaps is None:
        pk = _class_peaks(obj, peaks, None, config.max_peaks)
        heatmaps = heatmaps_from_peaks(pk, obj.channels, camera.size, sigma=sigma)
    else:
        _check_heatmaps(obj, heatmaps)
        if tuple(heatmaps.image_size) != camera.size:
            raise ValueError(f"heatmaps are for an image of {heatmaps.image_size}, the camera's is {camera.size}")
    props = propose_pairs(obj, camera, peaks, config, heatmaps)
    pk = _class_peaks(obj, peaks, heatmaps, config.max_peaks) if config.cap_explain_px is not None else None
    return refine_candidates(obj, camera, heatmaps, props, config, peaks=pk)
