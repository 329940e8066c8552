"""The keypoint detector: images of any size in, :class:`Heatmaps` (and peaks) out.

Images are letterboxed to the network's input size (aspect ratio kept, padding right and
bottom); the returned :class:`Heatmaps` carry the transform back to the ORIGINAL image, so
peaks come out in the caller's pixels.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from seethrough_pgm.images import read_image
from seethrough_pgm.paths import DATA_DIR

from .data import _letterbox
from .maps import Heatmaps, stride_transform
from .model import KeypointNet, ModelConfig, build_model, config_from_dict
from .peaks import peaks as _peaks

__all__ = ["KeypointDetector", "DEFAULT_WEIGHTS", "load_image", "as_rgb_uint8", "safe_torch_load"]

#: The shipped weights (trained on our synthetic renders; see ``docs/keypoints.md``).
DEFAULT_WEIGHTS = DATA_DIR / "keypoints" / "detector.pt"


def _numpy_scalar_globals() -> list:
    """What numpy scalars in older checkpoints need (``np.float64`` in their history): the
    scalar constructor and the numeric dtypes, nothing that can call other code."""
    core = getattr(np, "_core", None) or np.core
    dt = np.dtypes
    return [core.multiarray.scalar, np.dtype] + [
        getattr(dt, n) for n in ("Float16DType", "Float32DType", "Float64DType", "Int8DType",
                                 "Int16DType", "Int32DType", "Int64DType", "UInt8DType",
                                 "BoolDType") if hasattr(dt, n)]


def safe_torch_load(path: str | Path, what: str = "weights file"):
    """``torch.load(path, weights_only=True)``: tensors and plain containers only, so a crafted
    file cannot run code while it is read (numpy scalars are allowed for older checkpoints).

    Raises
    ------
    FileNotFoundError
        Where there is no file.
    ValueError
        For anything that does not unpickle under those rules, naming the path and ``what``.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no {what} there")
    try:
        with torch.serialization.safe_globals(_numpy_scalar_globals()):
            return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling problem is a bad file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{p}: not a {what} ({type(exc).__name__}: {first[:200]})") from None


def load_image(path: str | Path) -> np.ndarray:
    """Read an image file as RGB uint8 ``[H, W, 3]``; a clear ``ValueError`` if it is not one.

    The size caps of :mod:`seethrough_pgm.images` apply (checked from the header first).
    """
    return read_image(path)[0]


def as_rgb_uint8(image) -> np.ndarray:
    """Validate one image: RGB ``[H, W, 3]`` uint8, or float in [0, 1]; returns uint8.

    Raises
    ------
    ValueError
        For anything else (grey ``[H, W]`` or one-channel images, RGBA, empty arrays,
        integer types other than uint8, floats outside [0, 1] or NaN), naming what was given.
    """
    if isinstance(image, (str, Path)):
        return load_image(image)
    if hasattr(image, "mode") and hasattr(image, "convert"):  # a PIL image
        if image.mode not in ("RGB", "RGBA", "P"):
            raise ValueError(f"a {image.mode!r} PIL image (grey or non-colour); need RGB")
        return np.asarray(image.convert("RGB"))
    a = np.asarray(image) if not isinstance(image, np.ndarray) else image
    if isinstance(image, torch.Tensor):
        raise ValueError("pass a numpy array [H, W, 3], not a torch tensor")
    if a.size == 0:
        raise ValueError(f"empty image array of shape {a.shape}")
    if a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 1):
        raise ValueError(
            f"grey image of shape {a.shape}; the detector needs RGB [H, W, 3] "
            "(stack the grey channel three times if that is what you mean)"
        )
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected an RGB image of shape [H, W, 3], got shape {a.shape}")
    if a.dtype == np.uint8:
        return a
    if a.dtype in (np.float32, np.float64):
        if not np.isfinite(a).all():
            raise ValueError("float image values must be finite and in [0, 1], got NaN or inf")
        if a.min() < 0 or a.max() > 1:
            raise ValueError(
                f"float image values must be in [0, 1], got range [{a.min():.3g}, {a.max():.3g}]"
            )
        return np.round(a * 255).astype(np.uint8)
    raise ValueError(f"image dtype must be uint8 or float32/float64 in [0, 1], got {a.dtype}")


class KeypointDetector:
    """Keypoint maps for images of any size from a trained :class:`KeypointNet`.

    Parameters
    ----------
    model : KeypointNet
        A trained network (put in eval mode here).
    threshold : float
        Default peak threshold tau_m for :meth:`peaks`.
    nms_radius : float
        Default non-maximum suppression radius for :meth:`peaks`, in image pixels of a
        320-pixel-wide image (scaled with the image width).
    meta : dict, optional
        What the weights file says about itself (training command, data seed, figures).

    Examples
    --------
    >>> det = KeypointDetector.load_default()                # doctest: +SKIP
    >>> hm = det.heatmaps(image)                              # doctest: +SKIP
    >>> pk = det.peaks(hm)  # list, one [n_i, 3] (x, y, score) array per keypoint  # doctest: +SKIP
    """

    def __init__(
        self,
        model: KeypointNet,
        threshold: float = 0.3,
        nms_radius: float = 8.0,
        meta: dict | None = None,
    ) -> None:
        # channels-last convolutions: about 10% faster on this CPU
        self.model = model.eval().to(memory_format=torch.channels_last)
        self.config: ModelConfig = model.config
        self.threshold = float(threshold)
        self.nms_radius = float(nms_radius)
        self.meta = dict(meta or {})

    # ---------------------------------------------------------------- construction
    @classmethod
    def load(cls, path: str | Path, **kwargs) -> KeypointDetector:
        """Load weights written by ``seethrough train-keypoints`` (or a training checkpoint)."""
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no keypoint weights there")
        blob = safe_torch_load(p, "keypoint weights file")
        if not isinstance(blob, dict) or "config" not in blob:
            raise ValueError(f"{p}: not a keypoint weights file (no 'config')")
        try:
            config = config_from_dict(blob["config"])  # its "arch" picks the network class
            model = build_model(config)
            state = blob.get("ema") or blob.get("model") or blob.get("state_dict")
            state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
            model.load_state_dict(state)
            meta = dict(blob.get("meta", {}))
            side = p.with_suffix(".json")
            if side.is_file():
                meta.update(json.loads(side.read_text()))
        except Exception as exc:  # noqa: BLE001 - a readable file of the wrong content
            raise ValueError(f"{p}: not a usable keypoint weights file "
                             f"({type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''})") from None
        kwargs.setdefault("threshold", float(meta.get("threshold", 0.3)))
        kwargs.setdefault("nms_radius", float(meta.get("nms_radius", 8.0)))
        return cls(model, meta=meta, **kwargs)

    @classmethod
    def load_default(cls, **kwargs) -> KeypointDetector:
        """The shipped detector (``seethrough_pgm/data/keypoints/``); never touches the network."""
        if not DEFAULT_WEIGHTS.is_file():
            raise FileNotFoundError(
                f"shipped keypoint weights missing at {DEFAULT_WEIGHTS}; reinstall the package "
                "or train them with `seethrough train-keypoints`"
            )
        return cls.load(DEFAULT_WEIGHTS, **kwargs)

    # ---------------------------------------------------------------- properties
    @property
    def channels(self) -> tuple[str, ...]:
        return self.config.channels

    @property
    def sigma_map(self) -> float:
        """Sigma of the training targets, in map pixels (what the maps' peaks are shaped like)."""
        return float(self.meta.get("sigma", 1.0))

    @property
    def classes(self) -> tuple[str, ...]:
        """Object classes served, in channel order."""
        return tuple(c for c, _ in self.config.classes)

    # ---------------------------------------------------------------- inference
    def _prepare(self, images: Sequence) -> tuple[torch.Tensor, list[tuple]]:
        iw, ih = self.config.input_size
        batch = torch.zeros(len(images), 3, ih, iw, dtype=torch.uint8)
        geo = []
        for b, img in enumerate(images):
            a = as_rgb_uint8(img)
            H, W = a.shape[:2]
            # the same letterbox (PIL, antialiased) as the training data
            boxed, _, resized = _letterbox(Image.fromarray(a), (iw, ih))
            batch[b] = torch.from_numpy(boxed).permute(2, 0, 1)
            geo.append(((W, H), resized))
        return batch, geo

    @torch.no_grad()
    def heatmaps(self, images, *, batch_size: int = 16) -> Heatmaps | list[Heatmaps]:
        """Keypoint maps of one image, or of a batch.

        Parameters
        ----------
        images : array [H, W, 3] (uint8, or float in [0, 1]), PIL image or path; or a list of
            those, or an array [B, H, W, 3]
            One image gives one :class:`Heatmaps`; a list or 4-D array gives a list.
        batch_size : int
            Images per forward pass.

        Returns
        -------
        Heatmaps or list of Heatmaps
            Stride-4 maps of the network input, with ``scale``/``offset`` mapping ORIGINAL
            image coordinates to map coordinates.
        """
        single = not (
            isinstance(images, (list, tuple))
            or (isinstance(images, np.ndarray) and images.ndim == 4)
        )
        items = [images] if single else list(images)
        if not items:
            raise ValueError("no images given")
        out: list[Heatmaps] = []
        for start in range(0, len(items), batch_size):
            chunk = items[start : start + batch_size]
            batch, geo = self._prepare(chunk)
            x = KeypointNet.normalise(batch).contiguous(memory_format=torch.channels_last)
            logits = self.model(x)
            maps = torch.sigmoid(logits).numpy()
            for b, (size, resized) in enumerate(geo):
                scale, offset = stride_transform(self.config.stride, size, resized)
                out.append(
                    Heatmaps(
                        maps=np.ascontiguousarray(maps[b]),
                        channels=self.config.channels,
                        image_size=size,
                        stride=self.config.stride,
                        scale=scale,
                        offset=offset,
                        classes=self.config.channel_classes,
                    )
                )
        return out[0] if single else out

    def peaks(
        self,
        heatmaps: Heatmaps | Sequence[Heatmaps],
        threshold: float | None = None,
        nms_radius: float | None = None,
    ):
        """Peaks of one :class:`Heatmaps` (list per channel) or of a list of them.

        ``nms_radius`` defaults to the detector's, scaled by image width / 320.
        """
        many = not isinstance(heatmaps, Heatmaps)
        items = list(heatmaps) if many else [heatmaps]
        thr = self.threshold if threshold is None else threshold
        res = []
        for hm in items:
            r = self.nms_radius * hm.image_size[0] / 320 if nms_radius is None else nms_radius
            res.append(_peaks(hm, thr, r))
        return res if many else res[0]

    def detect(self, images, threshold: float | None = None, nms_radius: float | None = None):
        """``peaks(heatmaps(images))`` in one call."""
        return self.peaks(self.heatmaps(images), threshold, nms_radius)

    def __repr__(self) -> str:
        return (
            f"KeypointDetector(classes={self.classes}, channels={len(self.channels)}, "
            f"input_size={self.config.input_size}, threshold={self.threshold})"
        )
