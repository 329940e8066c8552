"""Stage (iii) of SeeThrough: candidates -> a binary factor graph -> MAP -> iterate.

Modules: :mod:`~seethrough_pgm.inference.config` (:class:`InferenceConfig`, also at its old
path ``seethrough_pgm.config``), :mod:`~seethrough_pgm.inference.graph` (one round's factor
graph, :func:`build_graph`), :mod:`~seethrough_pgm.inference.rounds` (:func:`infer`) and
:mod:`~seethrough_pgm.inference.occlusion` (occlusion-aware evidence, opt-in).

Each candidate (one fitted template placement) is a binary variable ``gamma_i`` of a
:class:`factors.FactorGraph`; the energy minimised is the paper's
``L_graph = sum_i gamma_i U_i + sum_ij gamma_i gamma_j P_ij`` plus hard exclusions.

Unary (paper Eq. U_i). ``U_i = w_unary * -logit(x_i) + unary_bias`` with
``x_i = |n (.) m|_F / |n (.) n|_F``: ``m`` the detector's maps of the candidate's class, ``n``
the candidate's own maps made by :func:`seethrough_pgm.keypoints.keypoint_maps` at its projected
keypoints (one Gaussian per channel, sigma = the detector's training sigma), norms over all
channels. Each channel of ``n`` is a single Gaussian, so the sums are taken on a window of
half-width ``ceil(3 sigma)`` map pixels around each projected keypoint (never a full map per
candidate); pixels outside the map count in neither norm. Mapping rule: ``x`` is not bounded by
1 (it exceeds 1 where the maps are wider or stronger than ``n``), so it is clipped to
``[eps_unary, 1 - eps_unary]`` before the logit; how often clipping fires (either side) is
reported in the statistics. ``x_i`` (clipped) is also the object's ``score``.

Pairwise (paper Eq. P_ij). For candidate pairs of classes with a pair prior whose floor
distance is below ``delta_r``: ``P_ij = w_pair * -logit(q_ij)``, added with
``factors.add_density_pairwise`` (the density-based pairwise factor). Mapping rule: with
``g_ij = density / peak density`` of the pair's relative pose (so g = 1 at the most likely
relative pose), ``q_ij = g_ij / (g_ij + pair_neutral)``, clipped to ``[eps_pair, 1 - eps_pair]``.
Then ``-logit(q) = log(pair_neutral) - log(g)``: a log-likelihood ratio against a neutral
relative density ``pair_neutral``. With the default ``pair_neutral = 1`` the pairwise term is a
pure penalty, 0 at the prior's mode and ``-log g`` elsewhere (the paper: pairwise costs prune,
they do not propose); clipping caps the penalty of implausible pairs at ``log(1/eps_pair)``.

Exclusions. Two candidates of one class whose 3D boxes overlap by more than
``exclusion_overlap`` of the smaller box (0: any intersection) cannot both be selected (a hard
constraint). Across classes only with ``exclusion_cross_class``.

Iterations (paper: refined fitting and refined selection). Round 1 solves the graph over all
candidates. Each later round (up to ``iterations``) first re-fits every unselected candidate
with the max-mixture prior against the selected objects within ``delta_r`` (the candidate
stage's refit entry point), then solves a graph over the unselected candidates only: selected
objects are fixed; candidates overlapping them are dropped (the exclusion with a fixed 1);
their influence on a candidate i is the extra unary
``w_context * -sum_k logit(q(o_i, o*_k) ** beta)`` over the fixed ``o*_k`` within ``delta_r``
(q as for the pairwise term; with beta < 1, q ** beta moves toward 1, turning plausible
neighbours of selected objects into rewards)
(no pairwise factors to them as well, which would count them twice); the new candidates keep
their pairwise factors among themselves. Stop when a round selects nothing new.

Occlusion-aware evidence (opt-in, ``occlusion_aware``; :mod:`~seethrough_pgm.inference.occlusion`).
In rounds after the first, a candidate keypoint hidden from the camera by a fixed object's 3D
box (the box wholly between the camera and the keypoint) leaves both norms of its unary ratio,
unless fewer than ``occlusion_min_visible`` counted keypoints would remain (then all count, as
before); with ``occlusion_claim_sigmas`` > 0 a keypoint within that many sigma of the same
keypoint of a nearer fixed object of its class counts with no evidence (the response is that
object's). ``occlusion_pairs`` adds the within-round version as pairwise factors (the change of
the hidden candidate's unary when both are selected). All off by default: on the simulated maps
none beat the paper's unary overall without costing the low-occlusion bin
(``docs/inference.md``, "Occlusion-aware evidence").

Ablations: ``pairwise=False`` drops every use of the prior (pairwise factors, context unaries,
prior refit); ``iterations=1`` stops after round 1.
"""

from __future__ import annotations

from seethrough_pgm.candidates.record import CandidateBlock
from seethrough_pgm.inference.config import (
    CONFIG_SCHEMA,
    CONFIG_VERSION,
    DEFAULT_CONFIG_PATH,
    FrozenDict,
    InferenceConfig,
)
from seethrough_pgm.inference.graph import (
    GraphInfo,
    PairDensity,
    _density_key,
    _MappedDensity,
    _name,
    _overlapping,
    _pairs_within,
    _power_eps,
    build_graph,
    clip_unit,
    neg_logit,
    pair_energies,
    unary_ratios,
)
from seethrough_pgm.inference.rounds import (
    InferenceResult,
    RefitFn,
    RoundGraph,
    _drop_overlapping,
    _stop_reason,
    _unaries,
    infer,
)

__all__ = [
    "CandidateBlock",
    "InferenceResult",
    "PairDensity",
    "RoundGraph",
    "build_graph",
    "clip_unit",
    "infer",
    "neg_logit",
    "pair_energies",
    "unary_ratios",
]

# names the old module had beside __all__ (and private helpers tests reach for)
_KEPT = (CONFIG_SCHEMA, CONFIG_VERSION, DEFAULT_CONFIG_PATH, FrozenDict, InferenceConfig, GraphInfo,
         RefitFn, _density_key, _drop_overlapping, _MappedDensity, _name, _overlapping,
         _pairs_within, _power_eps, _stop_reason, _unaries)
