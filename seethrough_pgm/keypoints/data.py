"""Keypoint training/evaluation data read from ``seethrough synth`` dataset folders.

A folder holds ``images/NNNNN.png`` and ``annotations/NNNNN.json`` (schema
``seethrough.annotation``). :func:`load_keypoint_data` reads it once into compact arrays at the
network's input size (images letterboxed as the detector does) and caches them as ``.npz``.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from seethrough_pgm.images import image_size

from .model import ModelConfig

__all__ = [
    "ImageRecords",
    "KeypointData",
    "FLAG_VISIBLE",
    "FLAG_OCCLUDED",
    "FLAG_OUTSIDE",
    "FLAG_ABSENT",
    "BIN_NAMES",
    "load_keypoint_data",
    "annotation_arrays",
    "take_images",
]

FLAG_VISIBLE, FLAG_OCCLUDED, FLAG_OUTSIDE, FLAG_ABSENT = 0, 1, 2, 3
_FLAGS = {"visible": FLAG_VISIBLE, "occluded": FLAG_OCCLUDED, "outside": FLAG_OUTSIDE}
BIN_NAMES = ("low", "medium", "heavy")


def take_images(data, idx):
    """The images ``idx`` of a per-image dataclass: every array field indexed on its first axis,
    ``names`` (a tuple) picked alike."""
    idx = np.asarray(idx)
    return replace(data, **{
        f.name: tuple(data.names[i] for i in idx) if f.name == "names" else getattr(data, f.name)[idx]
        for f in fields(data)
    })


class ImageRecords:
    """What a per-image data record shares (:class:`KeypointData`, the detector baseline's
    ``DetectionData``): ``images`` first, array fields indexed on the image axis, ``names``.

    Subclasses are frozen dataclasses with ``images``, ``bins``, ``image_sizes``, ``ratio``
    and ``names`` among their fields.
    """

    __slots__ = ()

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, idx):
        """The images ``idx`` (every field indexed alike; see :func:`take_images`)."""
        return take_images(self, idx)


@dataclass(frozen=True)
class KeypointData(ImageRecords):
    """Images and keypoints of a dataset, at the network input size.

    Attributes
    ----------
    images : uint8 [N, h, w, 3]
        Letterboxed to the config's input size.
    points : float32 [N, M, C, 2]
        Keypoints in INPUT pixel coordinates, per object slot ``M`` and output channel ``C``
        (NaN where the slot's object lacks that channel: other class, or no object).
    flags : int8 [N, M, C]
        FLAG_VISIBLE / FLAG_OCCLUDED / FLAG_OUTSIDE / FLAG_ABSENT.
    bins : int8 [N, M]
        Occlusion bin (index into BIN_NAMES) of each object slot, -1 when empty.
    image_sizes : int32 [N, 2]
        Original (W, H).
    ratio : float32 [N]
        Resize factor original -> input.
    names : tuple of str
        Image file stems.
    """

    images: np.ndarray
    points: np.ndarray
    flags: np.ndarray
    bins: np.ndarray
    image_sizes: np.ndarray
    ratio: np.ndarray
    names: tuple[str, ...]


def annotation_arrays(ann: dict, config: ModelConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``points [M, C, 2]`` (original pixels), ``flags [M, C]``, ``bins [M]`` of one annotation dict.

    Objects of a class the config does not serve are skipped; a served object's keypoints
    are looked up by name, so annotations may carry more keypoints than the class uses.
    """
    C = config.num_channels
    starts = {}
    s = 0
    for c, kps in config.classes:
        starts[c] = (s, kps)
        s += len(kps)
    classes = [o["class"] for o in ann["scene"]["objects"]]
    pts, fl, bins = [], [], []
    for o in ann["objects"]:
        cls = classes[o["index"]]
        if cls not in starts:
            continue
        s, kps = starts[cls]
        name_to_i = {n: i for i, n in enumerate(o["keypoint_names"])}
        p = np.full((C, 2), np.nan, np.float32)
        f = np.full(C, FLAG_ABSENT, np.int8)
        for j, k in enumerate(kps):
            i = name_to_i.get(k)
            if i is None:
                continue
            xy = o["keypoints_2d"][i]
            if xy is None or xy[0] is None or xy[1] is None:
                continue
            p[s + j] = xy
            f[s + j] = _FLAGS[o["visibility"][i]]
        pts.append(p)
        fl.append(f)
        bins.append(BIN_NAMES.index(o.get("occlusion_bin", "low")))
    if not pts:
        return np.zeros((0, C, 2), np.float32), np.zeros((0, C), np.int8), np.zeros(0, np.int8)
    return np.stack(pts), np.stack(fl), np.asarray(bins, np.int8)


def _letterbox(img, size):
    iw, ih = size
    W, H = img.size
    r = min(iw / W, ih / H)
    rw, rh = max(1, round(W * r)), max(1, round(H * r))
    out = np.zeros((ih, iw, 3), np.uint8)
    im = img.convert("RGB")
    if (rw, rh) != (W, H):
        im = im.resize((rw, rh), Image.BILINEAR, reducing_gap=None)
    out[:rh, :rw] = np.asarray(im)
    return out, r, (rw, rh)


def load_keypoint_data(
    folders: str | Path | Sequence[str | Path],
    config: ModelConfig,
    cache_dir: str | Path | None = None,
    limit: int | None = None,
    progress: bool = True,
) -> KeypointData:
    """Read dataset folders into a :class:`KeypointData` (cached as ``.npz`` under ``cache_dir``)."""
    if isinstance(folders, (str, Path)):
        folders = [folders]
    files: list[tuple[Path, Path]] = []
    for folder in folders:
        d = Path(folder)
        if not (d / "annotations").is_dir() or not (d / "images").is_dir():
            raise ValueError(f"{d}: not a dataset folder (needs images/ and annotations/)")
        for a in sorted((d / "annotations").glob("*.json")):
            files.append((d / "images" / f"{a.stem}.png", a))
    if limit is not None:
        files = files[:limit]
    if not files:
        raise ValueError(f"no annotations found in {[str(f) for f in folders]}")
    for ip, _ in files:  # headers only, before anything decodes: a bomb is refused up front
        image_size(ip, colour=False)

    key = hashlib.sha1(
        json.dumps(
            [
                config.to_dict()["classes"],
                list(config.input_size),
                [(str(i), i.stat().st_size, a.stat().st_mtime_ns) for i, a in files],
            ]
        ).encode()
    ).hexdigest()[:16]
    cache = Path(cache_dir) / f"kpdata_{key}.npz" if cache_dir else None
    if cache is not None and cache.is_file():
        z = np.load(cache, allow_pickle=False)
        return KeypointData(
            z["images"],
            z["points"],
            z["flags"],
            z["bins"],
            z["image_sizes"],
            z["ratio"],
            tuple(str(n) for n in z["names"]),
        )

    iw, ih = config.input_size
    N = len(files)
    images = np.zeros((N, ih, iw, 3), np.uint8)
    per = []
    sizes = np.zeros((N, 2), np.int32)
    ratio = np.zeros(N, np.float32)
    for n, (ip, ap) in enumerate(tqdm(files, desc="reading dataset", disable=not progress)):
        try:
            with Image.open(ip) as im:
                sizes[n] = im.size
                images[n], r, _ = _letterbox(im, (iw, ih))
        except (OSError, SyntaxError) as exc:  # truncated or corrupt data (the header was fine)
            raise ValueError(f"{ip}: cannot decode the image ({type(exc).__name__}: {exc})") from None
        ratio[n] = r
        try:
            ann = json.loads(ap.read_text())
            p, f, b = annotation_arrays(ann, config)
        except (UnicodeDecodeError, KeyError, TypeError, IndexError, ValueError) as exc:
            raise ValueError(f"{ap}: not a readable annotation ({type(exc).__name__}: {exc})") from None
        # original pixel centres -> input pixel centres
        per.append(((p + 0.5) * r - 0.5, f, b))
    M = max(1, max(len(b) for _, _, b in per))
    C = config.num_channels
    points = np.full((N, M, C, 2), np.nan, np.float32)
    flags = np.full((N, M, C), FLAG_ABSENT, np.int8)
    bins = np.full((N, M), -1, np.int8)
    for n, (p, f, b) in enumerate(per):
        points[n, : len(b)] = p
        flags[n, : len(b)] = f
        bins[n, : len(b)] = b
    data = KeypointData(
        images,
        points,
        flags,
        bins,
        sizes,
        ratio,
        tuple(f"{ip.parent.parent.name}/{ip.stem}" for ip, _ in files),
    )
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_suffix(".tmp.npz")
        np.savez(
            tmp,
            images=images,
            points=points,
            flags=flags,
            bins=bins,
            image_sizes=sizes,
            ratio=ratio,
            names=np.array(data.names),
        )
        tmp.replace(cache)
    return data
