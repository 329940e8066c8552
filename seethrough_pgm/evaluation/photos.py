"""Scoring on real photos with 2D chair boxes (no 3D ground truth).

A *photo folder* holds one folder per photo with ``img.jpg``, ``detections.json`` (a list of
``{"bbox": [x0, y0, x1, y1], "class": ...}`` in pixels) and optionally ``cam_K.txt`` (3x3
intrinsics; without it the camera is estimated), as in ``../shared/data/real``. It is read in
place: nothing is written there.

A mockup's chair box is the bounding rectangle of its projected 3D ``box`` (corners behind the
camera left out), clipped to the image; a box with no area left inside the image is dropped.
Boxes are matched one to one, greedily by IoU, at a threshold; a photo's *phantoms* are the
chairs found in a photo whose boxes hold no chair.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from seethrough_pgm.world.boxes import box_iou2d, project_boxes

#: The files of one photo; ``cam_K.txt`` is optional.
PHOTO_FILES = ("img.jpg", "detections.json")
INTRINSICS = "cam_K.txt"
#: IoU thresholds of the photo metrics.
THRESHOLDS = (0.5, 0.3)


@dataclass(frozen=True)
class PhotoItem:
    """One photo: its folder name, image, boxes file and intrinsics file (or None)."""

    stem: str
    image: Path
    detections: Path
    intrinsics: Path | None

    def boxes(self, cls: str = "chair") -> np.ndarray:
        """The photo's boxes of class ``cls``, float [n, 4] (x0, y0, x1, y1)."""
        return read_boxes(self.detections, cls)


def is_photo_folder(root: str | Path) -> bool:
    """True where ``root`` is no ``seethrough synth`` dataset and has at least one photo
    subfolder (``img.jpg`` and ``detections.json``)."""
    root = Path(root)
    if not root.is_dir() or (root / "manifest.json").exists() or (root / "annotations").is_dir():
        return False
    return any(all((d / f).is_file() for f in PHOTO_FILES) for d in root.iterdir() if d.is_dir())


def photo_items(root: str | Path) -> list[PhotoItem]:
    """The photos of a photo folder, sorted by name; subfolders without both
    :data:`PHOTO_FILES` are not photos and are left out."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such folder")
    out = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        if all((d / f).is_file() for f in PHOTO_FILES):
            k = d / INTRINSICS
            out.append(PhotoItem(d.name, d / PHOTO_FILES[0], d / PHOTO_FILES[1],
                                 k if k.is_file() else None))
    if not out:
        raise FileNotFoundError(f"{root}: no photo folders (each needs {' and '.join(PHOTO_FILES)})")
    return out


def read_boxes(path: str | Path, cls: str = "chair") -> np.ndarray:
    """Boxes of class ``cls`` from a ``detections.json``; a malformed entry is a ValueError
    naming the file, the entry and the offending value."""
    path = Path(path)
    try:
        dets = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(dets, list):
        raise ValueError(f"{path}: expected a list of {{'bbox', 'class'}}, got {type(dets).__name__}")
    boxes = []
    for i, d in enumerate(dets):
        if not isinstance(d, dict) or "bbox" not in d or "class" not in d:
            raise ValueError(f"{path}[{i}]: expected {{'bbox': [x0, y0, x1, y1], 'class': ...}}, got {d!r}")
        if d["class"] != cls:
            continue
        b = d["bbox"]
        if (not isinstance(b, list) or len(b) != 4
                or not all(isinstance(v, int | float) and np.isfinite(v) for v in b)
                or b[2] <= b[0] or b[3] <= b[1]):
            raise ValueError(f"{path}[{i}].bbox: expected [x0, y0, x1, y1] with x1 > x0, y1 > y0, got {b!r}")
        boxes.append(b)
    return np.asarray(boxes, float).reshape(-1, 4)


def photos_digest(items: Sequence[PhotoItem]) -> str:
    """sha256 over the photos' names and the bytes of their files (the cache key's data part)."""
    h = hashlib.sha256()
    for it in items:
        h.update(it.stem.encode() + b"\0")
        for p in (it.image, it.detections, it.intrinsics):
            h.update(b"-" if p is None else hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def mockup_boxes(mockup, camera, cls: str = "chair") -> np.ndarray:
    """Image boxes [n, 4] of the mockup's objects of class ``cls`` (:func:`project_boxes`;
    boxes with no area inside the image are dropped)."""
    objs = mockup.of_class(cls)
    if not objs:
        return np.zeros((0, 4))
    rects, kept = project_boxes(np.stack([o.box for o in objs]), camera)
    return rects[kept]


#: IoU of image boxes (one implementation, in :mod:`seethrough_pgm.world.boxes`).
iou2d = box_iou2d


def match_boxes(pred: np.ndarray, truth: np.ndarray, threshold: float) -> tuple[int, int, int]:
    """(true positives, false positives, false negatives): one-to-one matches, greedily by
    IoU (highest first, ties by index), each with IoU > ``threshold``."""
    iou = iou2d(pred, truth)
    tp = 0
    if iou.size:
        used_p, used_t = set(), set()
        flat = np.argsort(-iou, axis=None, kind="stable")
        for k in flat:
            i, j = divmod(int(k), iou.shape[1])
            if iou[i, j] <= threshold:
                break
            if i in used_p or j in used_t:
                continue
            used_p.add(i)
            used_t.add(j)
        tp = len(used_p)
    return tp, len(pred) - tp, len(truth) - tp


def _prf(tp: int, fp: int, fn: int) -> dict:
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return {"precision": p, "recall": r, "f1": 2 * p * r / (p + r) if p + r else 0.0,
            "tp": tp, "fp": fp, "fn": fn}


def photo_scores(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Per-photo record: counts, and (tp, fp, fn) at each of :data:`THRESHOLDS`."""
    return {"found": len(pred), "boxed": len(truth),
            "matches": {f"{t:g}": list(match_boxes(pred, truth, t)) for t in THRESHOLDS}}


def summarise(per_photo: dict[str, dict]) -> dict:
    """Pooled IoU2D precision, recall and F1 at each threshold, and phantoms per chair-free
    photo (None where every photo holds a chair), from :func:`photo_scores` records."""
    out = {"photos": len(per_photo), "boxed": sum(r["boxed"] for r in per_photo.values()),
           "found": sum(r["found"] for r in per_photo.values())}
    for t in THRESHOLDS:
        tp, fp, fn = (sum(r["matches"][f"{t:g}"][k] for r in per_photo.values()) for k in range(3))
        out[f"iou2d@{t:g}"] = _prf(tp, fp, fn)
    free = [r for r in per_photo.values() if r["boxed"] == 0]
    out["chair_free_photos"] = len(free)
    out["phantoms_per_chair_free_photo"] = (sum(r["found"] for r in free) / len(free)) if free else None
    return out
