"""Candidate object detection (paper, Section "Candidate Object Detection").

Stage (ii): lift detected 2D keypoints to 3D template candidates.

1. **Initial proposals** (:mod:`~seethrough_pgm.candidates.proposals`): every pair of detected
   keypoints of different types is fitted with the paper's ``L_init`` from several azimuths;
   the distinct minima are kept (plus depth and azimuth hypotheses).
2. **Refinement** (:mod:`~seethrough_pgm.candidates.refine`) against the soft keypoint maps
   with the paper's ``L``, coarse to fine, then ``L < tau_u`` filtering, near-duplicate merging
   and a per-image cap (:mod:`~seethrough_pgm.candidates.rank`).
3. **Refined fitting with the scene prior** (:func:`refine_candidates` with ``fixed=``): the
   max-mixture term of the pair prior against fixed, already selected objects.

Every pair and start is solved together: one batched Levenberg-Marquardt in torch with an
analytic Jacobian of the projection (and of the bilinear map sampling), float64, each problem
stopping once converged (``CandidateConfig.lm_ftol``; :mod:`~seethrough_pgm.candidates.fit`).
Hyper-parameters: :class:`CandidateConfig` (:mod:`~seethrough_pgm.candidates.config`). The one
record: :class:`Candidates` (:mod:`~seethrough_pgm.candidates.record`).
"""

from __future__ import annotations

from seethrough_pgm.candidates.config import CandidateConfig
from seethrough_pgm.candidates.fit import (
    _bilinear,
    _blur,
    _free_mask,
    _lm,
    _make,
    _Model,
    _threads,
    _wrap,
    _wrap_period,
    reference_pair_fit,
    solve_pairs,
)
from seethrough_pgm.candidates.generate import generate_candidates
from seethrough_pgm.candidates.proposals import (
    _azimuth_hypotheses,
    _class_peaks,
    _depth_factors,
    _geometric_azimuth,
    _kept_fits,
    heatmaps_from_peaks,
    pair_index,
    pair_problems,
    propose_pairs,
)
from seethrough_pgm.candidates.rank import _coverage_rank, _explained_away, _matched_peaks, _merge
from seethrough_pgm.candidates.record import CandidateBlock, Candidates, _ro
from seethrough_pgm.candidates.refine import _check_heatmaps, _prior_arrays, refine_candidates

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

# private helpers that tests and benchmarks reach for (import them from their modules)
_PRIVATE = (_azimuth_hypotheses, _bilinear, _blur, _check_heatmaps, _class_peaks, _coverage_rank,
            _depth_factors, _explained_away, _free_mask, _geometric_azimuth, _kept_fits, _lm, _make,
            _matched_peaks, _merge, _Model, _prior_arrays, _ro, _threads, _wrap, _wrap_period,
            CandidateBlock)
