"""Hyper-parameters of candidate generation (:class:`CandidateConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

__all__ = ["CandidateConfig"]


@dataclass(frozen=True)
class CandidateConfig:
    """Hyper-parameters of candidate generation (defaults are the shipped pipeline's).

    Why each default is what it is (measurements, failure cases): ``docs/candidates_notes.md``.

    Attributes
    ----------
    alpha1, alpha2 : float
        Weights of ``(s - 1)^2`` and ``|p|^2`` in both losses (paper: 1 and 1).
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
        Keep candidates with ``L < tau_u``; ``None``: ``K - 1.5`` (:meth:`tau`).
    merge_m, merge_deg : float
        Near-duplicates (closer than both) are merged, keeping the lower ``L``.
    max_candidates : int
        Cap per image and class (which ones: ``cap_explain_px`` and ``cap_rule``).
    max_peaks : int
        At most this many peaks per channel enter the pairs (the strongest).
    chunk : int
        Problems per batched solve (memory bound).
    threads : int
        torch threads during the solves (restored afterwards).
    pair_gate_m : float or None
        Skip a pair whose two rays meet the floor farther apart than the model database allows
        plus this slack (metres); ``None`` fits every pair (the paper's).
    refine_max_step : (float, float, float, float)
        Largest refinement step per iteration: translation (m), azimuth (degrees), scale,
        shape (standard deviations).
    refine_radius : (float, float) or None
        Box of the refinement around the pair fit: x and z within this many metres, theta within
        this many degrees; ``None`` (the paper's): unbounded.
    depth_scales : tuple of float
        Depth hypotheses of pairs of raised keypoints: each kept minimum re-solved with its
        scale locked at each factor times the free fit's; ``()`` (the paper's): none.
    floor_height_m : float
        Keypoints whose template height is at most this (metres) touch the floor.
    cap_explain_px : float or None
        How the cap chooses: ``None`` (the paper's) the lowest ``L``; a radius in image pixels
        within which a candidate's keypoints match peaks, for ``cap_rule``.
    depth_step_m : float or None
        Densify the depth hypotheses so that neighbouring ones lie at most this far apart on
        the floor; ``None``: ``depth_scales`` only.
    depth_max_hypotheses : int
        At most about this many depth hypotheses per pair minimum.
    vertical_pair_m : float or None
        Pairs whose template keypoints are horizontally closer than this start from
        ``vertical_starts`` azimuths; ``None``: off.
    vertical_starts : int
        Azimuth starts of those pairs (rounded up to a multiple of ``n_starts``).
    keep_unrefined : bool
        Let the unrefined pair fits compete with the refined ones in the filter, merge and cap.
    cap_rule : {"coverage", "explain"}
        With ``cap_explain_px``: ``"coverage"`` ranks a candidate by its best rank among the
        candidates matching one of its peaks, then by ``L``; ``"explain"`` ranks candidates
        whose matched peaks a better one covers last.
    azimuth_offsets_deg : tuple of float
        Opt-in azimuth hypotheses for raised pairs at near-equal template heights: re-solves
        with the azimuth locked at the rays' geometric azimuth plus each offset (degrees);
        ``()``: off (part of :meth:`high_recall`).
    azimuth_equal_height_m : float
        Template height difference (metres) below which a raised pair gets azimuth hypotheses.
    lm_ftol : float or None
        Levenberg-Marquardt stopping rule of every fit: a problem stops once a step lowers its
        cost by less than this fraction, or once ``lm_lam_stop`` damping says its steps keep
        failing; ``None``: every problem takes all ``init_iters`` / ``refine_iters``.
    lm_lam_stop : float
        The damping above which a problem whose step failed stops (with ``lm_ftol``).
    lm_prune_iter : int or None
        After every this many iterations of the pair fits, a start closer than ``lm_prune_frac`` times
        (``distinct_m``, ``distinct_deg``) to a cheaper start of its pair gives up: the starts
        of a pair fall into few minima, and the distinct-minima test keeps one of each anyway;
        ``None`` (the default): every start runs to the end. Opt-in: 5 takes about a sixth off
        the stage's CPU time on crowded images, but on the first 100 test images candidate
        recall fell from 0.8792 to 0.8778 (one chair; simulated maps 0.8925 both ways; 3, 5
        or 10, fraction 0.25 or 0.5 alike) (benchmarks/results/pipeline_speed/).
    lm_prune_frac : float
        That distance as a fraction of the distinct-minima tolerances.
    level_merge : float or None
        Between refinement levels (``blur``), a candidate closer than this fraction of
        (``merge_m``, ``merge_deg``) to one with a lower loss at that level is dropped before
        the next (finer) level: it would lose the final merge to it; ``None`` (the default):
        every candidate is refined at every level. Not in refits (``filter=False``). Opt-in:
        0.5 halves the finest level's work but moved LocAng F1 on 40 test images from 0.340
        to 0.329 (benchmarks/results/pipeline_speed/).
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
    lm_ftol: float | None = 1e-6
    lm_lam_stop: float = 1e4
    lm_prune_iter: int | None = None
    lm_prune_frac: float = 0.5
    level_merge: float | None = None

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
        if self.lm_prune_iter is not None and int(self.lm_prune_iter) < 1:
            raise ValueError(f"CandidateConfig.lm_prune_iter must be >= 1 or None, got {self.lm_prune_iter}")
        if not (math.isfinite(self.lm_prune_frac) and self.lm_prune_frac >= 0):
            raise ValueError(f"CandidateConfig.lm_prune_frac must be finite and >= 0, got {self.lm_prune_frac}")
        if self.level_merge is not None and not (math.isfinite(self.level_merge) and self.level_merge >= 0):
            raise ValueError(f"CandidateConfig.level_merge must be finite and >= 0 or None, got {self.level_merge}")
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

        Why the defaults miss such chairs: ``docs/candidates_notes.md``; ``benchmarks/chair_scale.py``
        measures it (docs/candidates.md, "Chairs of every size").
        """
        kw: dict[str, Any] = {"alpha1": 0.1, "depth_scales": cls.ALL_SIZES_DEPTH_SCALES}
        kw.update(changes)
        return cls(**kw)
