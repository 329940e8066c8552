"""Rounds of selection (paper: refined fitting and refined selection): :func:`infer`.

Round 1 solves the graph over all candidates; each later round re-fits the unselected ones
against the selected objects, drops those overlapping them and solves again over the rest (see
:mod:`seethrough_pgm.inference`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import solvers
from seethrough_pgm.candidates.record import Candidates
from seethrough_pgm.inference.config import InferenceConfig
from seethrough_pgm.inference.graph import (
    _name,
    build_graph,
    clip_unit,
    neg_logit,
    unary_ratios,
    unary_terms,
)
from seethrough_pgm.inference.occlusion import (
    claimed_keypoints,
    masked_ratio,
    pair_terms,
    visible_mask,
)
from seethrough_pgm.world.boxes import overlap_fraction

__all__ = ["InferenceResult", "RefitFn", "RoundGraph", "infer"]


# ------------------------------------------------------------------------------ rounds
@dataclass
class InferenceResult:
    """Selected candidates and how they were found.

    Attributes
    ----------
    selected : list of Candidates
        One block per class (in the order of ``classes``): the selected objects.
    scores : list of arrays
        Clipped unary ratio of each selected object.
    energies : list of arrays
        Its unary energy with the context term.
    iteration : list of int arrays
        Round (1-based) that selected each object.
    stats : list of dict
        Per round: candidates, selected, pairwise factors, exclusions, clipping counts,
        solver status, stop reason, energy, bound, times.
    graphs : list of RoundGraph
        With ``infer(..., keep_graphs=True)``: the factor graph each round solved and which
        candidate each variable is; else empty.
    """

    classes: tuple[str, ...]
    selected: list
    scores: list
    energies: list
    iteration: list
    stats: list = field(default_factory=list)
    graphs: list = field(default_factory=list)

    def count(self) -> int:
        return int(sum(len(b) for b in self.selected))


@dataclass(frozen=True)
class RoundGraph:
    """The selection problem of one round.

    Attributes
    ----------
    iteration : int
        Round, 1-based.
    graph : factors.FactorGraph
        Binary variables, one per candidate (1: selected); what the solver minimised.
    classes : tuple of str
        Class of each variable.
    candidate_ids : int array [n]
        Each variable's row in the ``candidates`` block of its class passed to :func:`infer`.
    """

    iteration: int
    graph: Any
    classes: tuple
    candidate_ids: np.ndarray

    def sidecar(self) -> dict:
        """JSON-ready description of the variables (round, class and candidate id of each)."""
        return {"iteration": int(self.iteration), "variables": len(self.candidate_ids),
                "classes": list(self.classes),
                "candidate_ids": [int(i) for i in self.candidate_ids]}


def _drop_overlapping(remaining: dict, fixed: Sequence[Candidates], config,
                      ids: dict | None = None) -> None:
    """Remove candidates whose box overlaps a fixed object's (same class, or any class with
    ``exclusion_cross_class``), in place (``ids``, the rows' candidate ids, alike)."""
    for c, b in remaining.items():
        fc = [f for f in fixed if (_name(f) == c or config.exclusion_cross_class) and len(f)]
        if not fc or not len(b):
            continue
        boxes = np.concatenate([f.boxes for f in fc])
        ov = overlap_fraction(b.boxes, boxes) > config.exclusion_overlap
        keep = np.flatnonzero(~ov.any(1))
        remaining[c] = b.select(keep)
        if ids is not None:
            ids[c] = ids[c][keep]


RefitFn = Callable[[Candidates, Sequence[Candidates]], Candidates]


def _unaries(block: Candidates, heatmaps, camera, sigma: float, config, occluders=None,
             fixed_same=None):
    """Unary energies, clipped ratios, clipping count, hidden-keypoint count, projected
    keypoints, counted-keypoint mask (None: all) and evidence mask (None: all; False: claimed
    by a fixed object) of a block; ``occluders`` ``[F, 7]``: boxes in front (occlusion-aware
    evidence), None: none; ``fixed_same``: the fixed objects of the block's class."""
    uv = camera.project(block.keypoints_3d)  # [n, K, 2]
    mask, evidence, n_hidden = None, None, 0
    if occluders is not None and len(occluders) and len(block):
        claimed = None
        if config.occlusion_claim_sigmas > 0 and fixed_same is not None and len(fixed_same):
            claimed = claimed_keypoints(uv, camera.depth(block.keypoints_3d),
                                        camera.project(fixed_same.keypoints_3d),
                                        camera.depth(fixed_same.keypoints_3d),
                                        config.occlusion_claim_sigmas * sigma)
            evidence = ~claimed
        mask, hidden = visible_mask(block.keypoints_3d, uv, camera, occluders,
                                    config.occlusion_min_visible, claimed)
        n_hidden = int(hidden.sum())
    if evidence is None:
        x = unary_ratios(uv, heatmaps, sigma, mask)
    else:
        a, b = unary_terms(uv, heatmaps, sigma)
        x = masked_ratio(a * evidence, b, mask)
    xc, clipped = clip_unit(x, config.eps_unary)
    # xc is clipped already: neg_logit's own clip (the same eps) changes nothing
    U = config.w_unary * neg_logit(xc, config.eps_unary) + config.unary_bias
    return U, xc, int(clipped.sum()), n_hidden, uv, mask, evidence


def _stop_reason(res) -> str | None:
    """Why the solver stopped (``completed``, ``time_limit``, ...), as a string."""
    r = getattr(res, "stop_reason", None)
    return None if r is None else str(getattr(r, "value", r))


def infer(
    candidates: Mapping[str, Candidates],
    heatmaps: Mapping[str, Any],
    camera,
    priors: Mapping,
    config: InferenceConfig | None = None,
    sigma: float | Mapping[str, float] = 4.0,
    refit: RefitFn | Mapping[str, RefitFn] | None = None,
    keep_graphs: bool = False,
    solver: solvers.Solver | None = None,
    evidence: Mapping[str, Any] | None = None,
) -> InferenceResult:
    """Select objects among candidates, round after round (see the module docstring).

    Parameters
    ----------
    candidates : mapping class -> Candidates
        The candidates of each class (e.g. :func:`seethrough_pgm.candidates.generate_candidates`);
        they enter the graph by :attr:`~seethrough_pgm.candidates.Candidates.loss`.
    heatmaps : mapping class -> Heatmaps
        The detector's maps of each class, channels in the class's keypoint order.
    camera : seethrough_pgm.camera.Camera
    priors : mapping (class_a, class_b) -> PairDensity
    config : InferenceConfig
    sigma : float or mapping class -> float
        Width of the candidates' own Gaussians (image pixels).
    refit : callable or mapping class -> callable, optional
        ``refit(unselected, fixed) -> Candidates``: re-fit with the max-mixture prior
        against the fixed objects (same rows, new parameters). None: no refit.
    keep_graphs : bool
        Keep each round's factor graph in :attr:`InferenceResult.graphs`.
    solver : solvers.Solver, optional
        A configured solver, used as it is instead of ``config.solver`` and
        ``config.solver_params`` (and ``config.seed``).
    evidence : mapping class -> BoxEvidence, optional
        More evidence per class (:mod:`seethrough_pgm.inference.evidence`): its
        ``energies(block, camera)`` are added to the unaries of that class's candidates in
        every round (after refits, so on the candidates' current boxes).

    Returns
    -------
    InferenceResult
    """
    config = config or InferenceConfig()
    if solver is None and config.solver not in solvers.registered():
        raise ValueError(f"unknown solver {config.solver!r}; registered: {solvers.registered()}")
    classes = tuple(candidates)
    sig = {c: float(sigma[c] if isinstance(sigma, Mapping) else sigma) for c in classes}
    remaining = {c: candidates[c] for c in classes}
    ids = {c: np.arange(len(candidates[c])) for c in classes}
    if config.max_candidates:
        for c in classes:
            b = remaining[c]
            if len(b) > config.max_candidates:
                keep = np.argsort(b.loss, kind="stable")[: config.max_candidates]
                remaining[c] = b.select(keep)
                ids[c] = ids[c][keep]
    graphs = []
    sel_blocks: dict[str, list] = {c: [] for c in classes}
    sel_scores: dict[str, list] = {c: [] for c in classes}
    sel_en: dict[str, list] = {c: [] for c in classes}
    sel_it: dict[str, list] = {c: [] for c in classes}
    stats = []
    for it in range(1, config.iterations + 1):
        t0 = time.perf_counter()
        fixed = [Candidates.concatenate(sel_blocks[c]) for c in classes if sel_blocks[c]]
        if it > 1:
            # drop candidates that overlap a fixed object (exclusion with a fixed 1)
            _drop_overlapping(remaining, fixed, config, ids)
            if config.pairwise and config.refit and refit is not None and fixed:
                for c in classes:
                    fn = refit.get(c) if isinstance(refit, Mapping) else refit
                    if fn is not None and len(remaining[c]):
                        remaining[c] = fn(remaining[c], fixed)
                # a refit may move a candidate onto a fixed object
                _drop_overlapping(remaining, fixed, config, ids)
        t_refit = time.perf_counter() - t0
        blocks = [remaining[c] for c in classes]
        occluders = None
        if config.occlusion_aware and it > 1 and fixed:
            occluders = np.concatenate([f.boxes for f in fixed if len(f)] or [np.zeros((0, 7))])
        un, ra, ncl, nhid, uvs, masks, evs = [], [], 0, 0, [], [], []
        for c, b in zip(classes, blocks, strict=True):
            fs = Candidates.concatenate(sel_blocks[c]) if occluders is not None and sel_blocks[c] else None
            U, x, k, h, uv, mk, ev = _unaries(b, heatmaps[c], camera, sig[c], config, occluders, fs)
            if evidence is not None and c in evidence and len(b):
                U = U + evidence[c].energies(b, camera)
            evs.append(ev)
            un.append(U)
            ra.append(x)
            ncl += k
            nhid += h
            uvs.append(uv)
            masks.append(np.ones(uv.shape[:2], bool) if mk is None else mk)
        t1 = time.perf_counter()
        graph, info = build_graph(blocks, un, ra, priors, config, fixed=fixed if it > 1 else (),
                                  unary_clipped=ncl)
        n_occ_pairs = 0
        if config.occlusion_pairs and graph.n_variables > 1:
            terms = [unary_terms(uv, heatmaps[c], sig[c]) for c, uv in zip(classes, uvs, strict=True)]
            terms = [(a if ev is None else a * ev, b) for (a, b), ev in zip(terms, evs, strict=True)]
            edges, e11 = pair_terms(blocks, terms, masks, uvs, camera, config)
            if len(edges):
                tables = np.zeros((len(edges), 2, 2))
                tables[:, 1, 1] = e11
                graph.add_pairwise(edges, tables)
            n_occ_pairs = len(edges)
        t2 = time.perf_counter()
        n = graph.n_variables
        if keep_graphs:
            graphs.append(RoundGraph(
                it, graph, tuple(c for c, b in zip(classes, blocks, strict=True) for _ in range(len(b))),
                np.concatenate([ids[c] for c in classes]).astype(np.int64) if classes else np.zeros(0, np.int64)))
        fallback = False
        if n:
            if solver is not None:
                res = solver.solve(graph)
            else:
                params = dict(config.solver_params)
                if "seed" not in params and "seed" in solvers.get(config.solver).param_names():
                    params["seed"] = config.seed
                res = solvers.solve(graph, config.solver, **params)
            labels = np.asarray(res.labels, int)
            status, energy, bound = str(res.status), float(res.energy), res.bound
            stop_reason = _stop_reason(res)
            # an unproven labeling may be worse than selecting nothing (always feasible: every
            # hard constraint here forbids selecting, never requires it)
            empty = np.zeros(n, int)
            e0 = float(graph.energy(empty))
            if not energy <= e0:
                labels, energy, fallback = empty, e0, True
        else:
            labels = np.zeros(0, int)
            status, energy, bound, stop_reason = "EMPTY", 0.0, None, None
        t3 = time.perf_counter()
        offs = np.cumsum([0] + [len(b) for b in blocks])
        new = 0
        for bi, c in enumerate(classes):
            lab = labels[offs[bi]:offs[bi + 1]].astype(bool)
            idx = np.flatnonzero(lab)
            if len(idx):
                sel_blocks[c].append(blocks[bi].select(idx))
                sel_scores[c].append(ra[bi][idx])
                sel_en[c].append((info.unary + info.context)[offs[bi] + idx])
                sel_it[c].append(np.full(len(idx), it))
                new += len(idx)
            remaining[c] = blocks[bi].select(np.flatnonzero(~lab))
            ids[c] = ids[c][~lab]
        stats.append({
            "iteration": it, "candidates": n, "selected": new,
            "pairwise_factors": info.n_pairwise, "exclusions": info.n_exclusions,
            "unary_clipped": info.unary_clipped, "pair_terms": info.n_pair_terms,
            "pair_clipped": info.pair_clipped, "solver": config.solver, "status": status,
            "stop_reason": stop_reason, "empty_fallback": fallback,
            "energy": energy, "bound": None if bound is None else float(bound),
            "time_refit": t_refit, "time_unary": t1 - t0 - t_refit, "time_graph": t2 - t1,
            "time_solve": t3 - t2,
        })
        if config.occlusion_aware:
            stats[-1]["hidden_keypoints"] = nhid
        if config.occlusion_pairs:
            stats[-1]["occlusion_pairs"] = n_occ_pairs
        if new == 0:
            break

    def cat(lst, empty):
        return np.concatenate(lst) if lst else empty

    selected = []
    for c in classes:
        if sel_blocks[c]:
            selected.append(Candidates.concatenate(sel_blocks[c]))
        else:
            selected.append(candidates[c].select(np.zeros(0, int)))
    return InferenceResult(
        classes=classes, selected=selected,
        scores=[cat(sel_scores[c], np.zeros(0)) for c in classes],
        energies=[cat(sel_en[c], np.zeros(0)) for c in classes],
        iteration=[cat(sel_it[c], np.zeros(0, int)) for c in classes],
        stats=stats, graphs=graphs,
    )

