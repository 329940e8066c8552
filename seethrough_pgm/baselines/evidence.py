"""The detector baseline as an evidence source for SeeThrough's unaries.

:class:`DetectorEvidence` runs the box detector (:class:`~seethrough_pgm.baselines.detector.CenterNetDetector`)
on the image at a low threshold and hands its boxes and scores to the factor graph as
:class:`seethrough_pgm.inference.evidence.BoxEvidence` with learnt weights (see that module).
The shipped weights are ``seethrough_pgm/data/baselines/fusion.json``, learnt on synthetic val
renders by ``benchmarks/evidence_fusion.py fit`` (never on photos).

>>> from seethrough_pgm.pipeline import SeeThrough
>>> st = SeeThrough(evidence=[DetectorEvidence.load_default()])  # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from seethrough_pgm.baselines.detector import CenterNetDetector
from seethrough_pgm.inference.evidence import BoxEvidence, FusionWeights
from seethrough_pgm.paths import DATA_DIR

__all__ = ["DEFAULT_FUSION", "DetectorEvidence", "EVIDENCE_THRESHOLD"]

#: The shipped fusion weights of the shipped detector.
DEFAULT_FUSION = DATA_DIR / "baselines" / "fusion.json"
#: Detections down to this centre-heatmap score count as evidence (far below the baseline's
#: own threshold: a weak detection is still support, and its score says how much).
EVIDENCE_THRESHOLD = 0.05


class DetectorEvidence:
    """``__call__(image, camera) -> {class: BoxEvidence}`` from the box detector.

    Parameters
    ----------
    detector : CenterNetDetector
    weights : FusionWeights
    threshold : float
        Lowest detection score kept (default :data:`EVIDENCE_THRESHOLD`).
    max_detections : int
    """

    name = "detector"

    def __init__(self, detector: CenterNetDetector, weights: FusionWeights,
                 threshold: float = EVIDENCE_THRESHOLD, max_detections: int = 60) -> None:
        if not 0 <= threshold < 1:
            raise ValueError(f"threshold must be in [0, 1), got {threshold!r}")
        if max_detections < 1:
            raise ValueError(f"max_detections must be >= 1, got {max_detections!r}")
        self.detector = detector
        self.detector.threshold = float(threshold)
        self.detector.max_detections = int(max_detections)
        self.weights = weights
        self.cls = str(detector.config.cls)

    @classmethod
    def load_default(cls, fusion: str | Path | None = None, **kwargs) -> DetectorEvidence:
        """The shipped detector with the shipped (or the given) fusion weights."""
        path = Path(fusion) if fusion is not None else DEFAULT_FUSION
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no fusion weights there; learn them with "
                                    "`python benchmarks/evidence_fusion.py fit`")
        return cls(CenterNetDetector.load_default(), FusionWeights.load(path), **kwargs)

    def boxes(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The detector's boxes [m, 4] and scores [m] (after NMS) on ``image``."""
        b, s, _ = self.detector.detect(image)
        return np.asarray(b, float).reshape(-1, 4), np.clip(np.asarray(s, float).reshape(-1), 0, 1)

    def __call__(self, image: np.ndarray, camera) -> dict[str, BoxEvidence]:
        b, s = self.boxes(image)
        return {self.cls: BoxEvidence(b, s, self.weights, self.name)}
