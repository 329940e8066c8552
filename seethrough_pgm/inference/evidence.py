"""Evidence from other networks as unary factors: a box detector's support for a candidate.

The paper's unary scores a candidate by its keypoint maps alone. A second network that looks
at the image differently (a box detector) can confirm or deny the same candidate; its verdict
enters the candidate's unary as one more term with a learnt weight::

    U_i = w_unary * -logit(x_i) + unary_bias  +  weight * -logit(e_i) + shift

where ``e_i = max_j score_j * IoU(rect_i, box_j)`` is the best detection's support for the
candidate's projected 3D box ``rect_i`` (clipped to ``[floor, 1 - floor]``: a candidate no
detection covers pays a bounded price, so heavily occluded chairs the detector misses stay
selectable). ``weight`` and ``shift`` come from a logistic regression of "the candidate is a
true object" on ``(logit x, logit e)`` over candidates of synthetic val renders
(``benchmarks/evidence_fusion.py fit``), scaled so that the keypoint term keeps its weight
``w_unary``: the pairwise terms and thresholds tuned against it keep their meaning.

A source is anything with ``__call__(image, camera) -> {class: BoxEvidence}``
(:class:`EvidenceSource`); :class:`seethrough_pgm.baselines.evidence.DetectorEvidence` wraps
the detector baseline. Pass sources to :class:`seethrough_pgm.pipeline.SeeThrough`
(``evidence=[...]``), or the per-class :class:`BoxEvidence` to :func:`~seethrough_pgm.inference.infer`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from factors import neg_logit
from seethrough_pgm.atomic import write_json
from seethrough_pgm.world.boxes import box_iou2d, project_boxes

__all__ = ["BoxEvidence", "EvidenceSource", "EvidenceSum", "FusionWeights", "box_support", "describe", "gather"]


@dataclass(frozen=True)
class FusionWeights:
    """Learnt weights of one evidence source (see the module docstring).

    ``weight``: energy per unit of ``-logit(e)``; ``shift``: energy added to every candidate's
    unary; ``floor``: the clip of ``e`` (both ends); ``fitted_on``: what they were learnt on.
    """

    weight: float
    shift: float
    floor: float = 0.02
    fitted_on: str = ""

    def __post_init__(self) -> None:
        for k in ("weight", "shift", "floor"):
            v = getattr(self, k)
            if not np.isfinite(v):
                raise ValueError(f"FusionWeights.{k} must be finite, got {v!r}")
        if self.weight < 0:
            raise ValueError(f"FusionWeights.weight must be >= 0 (support never costs), got {self.weight!r}")
        if not 0 < self.floor < 0.5:
            raise ValueError(f"FusionWeights.floor must be in (0, 0.5), got {self.floor!r}")

    def to_dict(self) -> dict:
        """JSON-ready dict (the inverse of :meth:`from_dict`)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FusionWeights:
        """Build from :meth:`to_dict`'s dict; unknown keys are refused by name."""
        known = {"weight", "shift", "floor", "fitted_on"}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"FusionWeights: unknown key {bad[0]!r}; known: {sorted(known)}")
        return cls(**{k: (str(v) if k == "fitted_on" else float(v)) for k, v in d.items()})

    def save(self, path: str | Path) -> Path:
        """Write as JSON."""
        return write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> FusionWeights:
        """Read :meth:`save`'s JSON."""
        return cls.from_dict(json.loads(Path(path).read_text()))


def box_support(rects: np.ndarray, boxes: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """``max_j scores_j * IoU(rects_i, boxes_j)`` per rect ``[n]`` (0 for a NaN rect or no box)."""
    rects = np.asarray(rects, float).reshape(-1, 4)
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    scores = np.asarray(scores, float).reshape(-1)
    if len(boxes) != len(scores):
        raise ValueError(f"box_support: {len(boxes)} boxes but {len(scores)} scores")
    out = np.zeros(len(rects))
    ok = np.isfinite(rects).all(1)
    if ok.any() and len(boxes):
        out[ok] = (box_iou2d(rects[ok], boxes) * scores[None, :]).max(1)
    return out


@dataclass(frozen=True)
class BoxEvidence:
    """One image's detections of one class, and how much they weigh in the unary."""

    boxes: np.ndarray  # [m, 4] image pixels (x0, y0, x1, y1)
    scores: np.ndarray  # [m] in [0, 1]
    weights: FusionWeights
    name: str = "detector"

    def __post_init__(self) -> None:
        b = np.asarray(self.boxes, float).reshape(-1, 4)
        s = np.asarray(self.scores, float).reshape(-1)
        if len(b) != len(s):
            raise ValueError(f"BoxEvidence: {len(b)} boxes but {len(s)} scores")
        if not (np.isfinite(b).all() and np.isfinite(s).all()):
            raise ValueError("BoxEvidence: boxes and scores must be finite")
        if len(s) and (s.min() < 0 or s.max() > 1):
            raise ValueError(f"BoxEvidence: scores must lie in [0, 1], got {s.min():.3g}..{s.max():.3g}")
        object.__setattr__(self, "boxes", b)
        object.__setattr__(self, "scores", s)

    def support(self, block, camera) -> np.ndarray:
        """``e_i`` of each candidate of ``block`` (its 3D box projected by ``camera``)."""
        rects, _ = project_boxes(block.boxes, camera)
        return box_support(rects, self.boxes, self.scores)

    def energies(self, block, camera) -> np.ndarray:
        """The unary term of each candidate: ``weight * -logit(clip(e)) + shift``."""
        f = self.weights.floor
        e = np.clip(self.support(block, camera), f, 1 - f)
        return self.weights.weight * neg_logit(e, f) + self.weights.shift


class EvidenceSource(Protocol):
    """Anything that looks at the image and returns per-class :class:`BoxEvidence`."""

    def __call__(self, image: np.ndarray, camera) -> Mapping[str, BoxEvidence]: ...


@dataclass(frozen=True)
class EvidenceSum:
    """Several sources' evidence for one class: their energies add."""

    parts: tuple

    def energies(self, block, camera) -> np.ndarray:
        return np.sum([p.energies(block, camera) for p in self.parts], axis=0)


def gather(sources, image: np.ndarray, camera) -> dict[str, Any]:
    """Run every source on the image: class -> BoxEvidence (or EvidenceSum where several
    sources speak of one class)."""
    per: dict[str, list] = {}
    for src in sources:
        got = src(image, camera)
        if not isinstance(got, Mapping):
            raise TypeError(f"an evidence source must return a mapping class -> BoxEvidence, "
                            f"got {type(got).__name__} from {type(src).__name__}")
        for c, ev in got.items():
            if not hasattr(ev, "energies"):
                raise TypeError(f"evidence for class {c!r} has no energies(block, camera)")
            per.setdefault(str(c), []).append(ev)
    return {c: v[0] if len(v) == 1 else EvidenceSum(tuple(v)) for c, v in per.items()}


def describe(evidence: Mapping[str, Any]) -> dict:
    """What the mockup records of the evidence used: per class, each source's name, number of
    boxes and weights."""
    out = {}
    for c, ev in evidence.items():
        parts = ev.parts if isinstance(ev, EvidenceSum) else (ev,)
        out[c] = [{"name": getattr(p, "name", type(p).__name__),
                   "boxes": int(len(getattr(p, "boxes", ()))),
                   **({"weights": p.weights.to_dict()} if hasattr(p, "weights") else {})}
                  for p in parts]
    return out
