"""A SIMULATED keypoint detector, for controlled studies of the later stages.

It never looks at pixels: it renders heatmaps from the ground-truth keypoints of an
annotation, with configurable localisation noise, a drop rate that rises with occlusion, and
false positives. Use it to ask "how would candidates/inference fare with a detector of this
quality?"; it is never the default detector (that is
:class:`~seethrough_pgm.keypoints.detector.KeypointDetector`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .maps import Heatmaps, keypoint_maps, stride_transform
from .model import CHAIR_KEYPOINTS

__all__ = ["SimulatedDetector"]

_FLAGS = {"visible": 0, "occluded": 1, "outside": 2}


@dataclass(frozen=True)
class SimulatedDetector:
    """Heatmaps simulated from ground truth (a simulation, not a detector).

    Parameters
    ----------
    channels : tuple of str
        Keypoint names, one map each, looked up by name in the annotation.
    cls : str
        Object class whose keypoints are simulated.
    stride : int
        Output stride of the simulated maps.
    sigma : float
        Gaussian sigma of each response, in IMAGE pixels.
    noise_px : float
        Standard deviation of the localisation noise, image pixels (per axis).
    drop_visible, drop_occluded : float
        Probability that a visible / occluded keypoint gives no response.
    drop_per_occlusion : float
        Added to the drop probability per unit of the object's occlusion measure (the
        paper's measure: mean number of objects along rays through its box).
    false_positives : float
        Expected number of spurious responses per channel per image (Poisson).
    score_range, fp_score_range : (float, float)
        Peak heights of true and of spurious responses (uniform).
    seed : int
        Base seed; each call mixes it with the annotation's own seed (or ``seed=``).
    """

    channels: tuple[str, ...] = CHAIR_KEYPOINTS
    cls: str = "chair"
    stride: int = 4
    sigma: float = 4.0
    noise_px: float = 2.0
    drop_visible: float = 0.05
    drop_occluded: float = 0.3
    drop_per_occlusion: float = 0.1
    false_positives: float = 0.3
    score_range: tuple[float, float] = (0.6, 1.0)
    fp_score_range: tuple[float, float] = (0.3, 0.7)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop_visible", "drop_occluded"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        for name in ("noise_px", "drop_per_occlusion", "false_positives"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        if not self.sigma > 0:
            raise ValueError(f"sigma must be > 0, got {self.sigma}")
        if int(self.stride) != self.stride or self.stride < 1:
            raise ValueError(f"stride must be a positive integer, got {self.stride}")

    def heatmaps(self, annotation, *, seed: int | None = None) -> Heatmaps:
        """Simulated heatmaps of one annotated image.

        Parameters
        ----------
        annotation : seethrough_pgm.world.schema.Annotation or its JSON dict
        seed : int, optional
            Overrides the per-image seed (default: the annotation's ``seed``, else 0).
        """
        d = annotation.to_dict() if hasattr(annotation, "to_dict") else annotation
        cam = d["camera"]
        W, H = int(cam["width"]), int(cam["height"])
        classes = [o["class"] for o in d["scene"]["objects"]]
        pts, flags, occ = [], [], []
        for o in d["objects"]:
            if classes[o["index"]] != self.cls:
                continue
            idx = {n: i for i, n in enumerate(o["keypoint_names"])}
            p = np.full((len(self.channels), 2), np.nan)
            f = np.full(len(self.channels), 2, np.int64)
            for c, name in enumerate(self.channels):
                i = idx.get(name)
                xy = o["keypoints_2d"][i] if i is not None else None
                if xy is None or xy[0] is None or xy[1] is None:
                    continue
                p[c] = xy
                f[c] = _FLAGS[o["visibility"][i]]
            pts.append(p)
            flags.append(f)
            occ.append(float(o.get("occlusion", 0.0)))
        s = d.get("seed") if seed is None else seed
        return self.from_points(
            np.asarray(pts).reshape(-1, len(self.channels), 2),
            np.asarray(flags).reshape(-1, len(self.channels)),
            np.asarray(occ),
            (W, H),
            seed=0 if s is None else int(s),
        )

    def from_points(
        self, points, flags, occlusion, image_size: tuple[int, int], *, seed: int = 0
    ) -> Heatmaps:
        """Simulated heatmaps from arrays.

        Parameters
        ----------
        points : [N, C, 2] ground-truth keypoints in image pixels (NaN = absent).
        flags : [N, C] 0 visible, 1 occluded, 2 outside (outside ones never respond).
        occlusion : [N] the objects' occlusion measures.
        image_size : (W, H).
        """
        points = np.asarray(points, float)
        flags = np.asarray(flags)
        occlusion = np.asarray(occlusion, float)
        C = len(self.channels)
        if points.ndim != 3 or points.shape[1:] != (C, 2):
            raise ValueError(f"points must have shape (N, {C}, 2), got {points.shape}")
        if flags.shape != points.shape[:2] or occlusion.shape != points.shape[:1]:
            raise ValueError("flags must be [N, C] and occlusion [N] for points [N, C, 2]")
        W, H = image_size
        rng = np.random.default_rng([self.seed, seed])
        st = self.stride
        scale, offset = stride_transform(st, (W, H))
        shape = (math.ceil(H / st), math.ceil(W / st))
        sig = self.sigma * scale[0]
        N = len(points)
        p_drop = np.where(flags == 0, self.drop_visible, self.drop_occluded)
        p_drop = np.clip(p_drop + self.drop_per_occlusion * occlusion[:, None], 0, 1)
        keep = (flags != 2) & np.isfinite(points).all(-1) & (rng.random((N, C)) >= p_drop)
        noisy = points + rng.normal(0, self.noise_px, points.shape)
        noisy = np.where(keep[..., None], noisy, np.nan)
        amp = rng.uniform(*self.score_range, (N, C))
        maps = np.zeros((C, *shape), np.float32)
        if N:
            m = keypoint_maps(noisy * scale + offset, shape, sig) * amp[..., None, None]
            maps = m.max(axis=0).astype(np.float32)
        n_fp = rng.poisson(self.false_positives, C)
        if n_fp.sum():
            ch = np.repeat(np.arange(C), n_fp)
            xy = rng.uniform([0, 0], [W, H], (len(ch), 2))
            a = rng.uniform(*self.fp_score_range, len(ch))
            fp = keypoint_maps(xy * scale + offset, shape, sig) * a[:, None, None]
            np.maximum.at(maps, ch, fp.astype(np.float32))
        return Heatmaps(
            maps, tuple(self.channels), (W, H), st, scale, offset, classes=(self.cls,) * C
        )
