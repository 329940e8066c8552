"""A toy dataset in the ``seethrough synth`` folder format: stick-figure chairs on noise.

For smoke tests of the training loop and the CLI without the renderer (fast, deterministic);
never for the shipped weights. Each object is drawn as lines between its 8 keypoints; a
random grey box drawn on top hides some, which are flagged ``occluded``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from .model import CHAIR_KEYPOINTS

__all__ = ["write_toy_dataset"]

# stick figure in object units: x right, y down
_SHAPE = np.array(
    [
        [-0.4, -1.0],
        [0.4, -1.0],  # back top
        [-0.45, 0.0],
        [0.45, 0.0],  # seat front
        [-0.45, 0.8],
        [0.45, 0.8],  # front legs
        [-0.3, 0.6],
        [0.3, 0.6],  # rear legs
    ]
)
_EDGES = [(0, 1), (0, 2), (1, 3), (2, 3), (2, 4), (3, 5), (2, 6), (3, 7), (0, 6), (1, 7)]


def write_toy_dataset(
    out: str | Path, n: int, seed: int = 0, size: tuple[int, int] = (320, 240), max_objects: int = 3
) -> Path:
    """Write ``n`` toy images and annotations under ``out`` (returns ``out``)."""
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "annotations").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    W, H = size
    for i in range(n):
        bg = rng.integers(40, 200, 3)
        img = np.clip(bg + rng.normal(0, 20, (H, W, 3)), 0, 255).astype(np.uint8)
        im = Image.fromarray(img)
        dr = ImageDraw.Draw(im)
        objs, scene = [], []
        for k in range(int(rng.integers(1, max_objects + 1))):
            s = rng.uniform(0.12, 0.25) * H
            c = np.array([rng.uniform(0.15, 0.85) * W, rng.uniform(0.35, 0.7) * H])
            shear = rng.uniform(-0.3, 0.3)
            A = np.array([[1.0, shear], [0.0, 1.0]]) * s
            pts = _SHAPE @ A.T + c
            col = tuple(int(v) for v in rng.integers(0, 255, 3))
            for a, b in _EDGES:
                dr.line([tuple(pts[a]), tuple(pts[b])], fill=col, width=3)
            vis = ["visible"] * 8
            if rng.random() < 0.5:  # an occluder over part of it
                x0, y0 = pts.min(0) + rng.uniform(0, 0.5, 2) * (pts.max(0) - pts.min(0))
                x1, y1 = np.array([x0, y0]) + rng.uniform(0.3, 0.6, 2) * (pts.max(0) - pts.min(0))
                dr.rectangle([x0, y0, x1, y1], fill=(128, 128, 128))
                inside = (
                    (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
                )
                vis = ["occluded" if v else "visible" for v in inside]
            vis = [
                ("outside" if not (0 <= p[0] < W and 0 <= p[1] < H) else v)
                for p, v in zip(pts, vis, strict=True)
            ]
            scene.append({"class": "chair"})
            objs.append(
                {
                    "index": k,
                    "keypoint_names": list(CHAIR_KEYPOINTS),
                    "keypoints_2d": pts.round(3).tolist(),
                    "visibility": vis,
                    "occlusion_bin": "low" if all(v == "visible" for v in vis) else "medium",
                }
            )
        im.save(out / "images" / f"{i:05d}.png")
        ann = {"schema": "toy", "scene": {"objects": scene}, "objects": objs}
        (out / "annotations" / f"{i:05d}.json").write_text(json.dumps(ann))
    (out / "manifest.json").write_text(json.dumps({"seed": seed, "n": n, "generator": "toy"}))
    return out
