"""Keypoint network v2: an ImageNet-pretrained EfficientNet-Lite0 encoder with an FPN decoder.

Output contract, the same as :class:`~seethrough_pgm.keypoints.model.KeypointNet`'s, so the
detector, the training evaluation and the pipeline take either network unchanged:

- ``forward`` takes images normalised by ``KeypointNet.normalise`` (``(x - 0.45) / 0.25``,
  x in [0, 1]) and returns keypoint logits ``[B, C, H / stride, W / stride]``, one channel per
  keypoint of every class in ``config.classes``, in that order (chair's ``CHAIR8``, then the
  table's, ...). The TensorFlow normalisation the backbone was trained with is applied inside.
- The default input is the full 320x240 render with output stride 8: a 40x30 map, the same
  map grid over the original image as today's network's (160x120 input, stride 4), so sigma
  (1 map pixel = 8 original pixels), peak radii and thresholds keep their meaning.
- ``config.centre`` adds a chair-presence head: one channel per class, a Gaussian at each
  object's keypoint centroid (``forward_heads`` returns it beside the keypoint logits;
  ``forward`` leaves it out so :class:`Heatmaps` only ever hold keypoints).

The weights file records ``config.arch`` (``"efficientnet_lite0_fpn"``); ``KeypointDetector.
load`` picks the class from it (``model.build_model``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .backbone import FEATURE_CHANNELS, FEATURE_STRIDES, MEAN_255, STD_255, efficientnet_lite0
from .maps import Heatmaps, stride_transform
from .model import CHAIR_KEYPOINTS, ClassChannels, KeypointNet

__all__ = ["ARCH", "EfficientKeypointConfig", "EfficientKeypointNet", "centre_heatmaps"]

ARCH = "efficientnet_lite0_fpn"


@dataclass(frozen=True)
class EfficientKeypointConfig(ClassChannels):
    """Architecture and output layout of an :class:`EfficientKeypointNet`.

    Attributes
    ----------
    classes : tuple of (class name, tuple of keypoint names)
        Object classes served, in channel order.
    input_size : (W, H)
        Network input (images are letterboxed to it); multiples of the stride (the encoder's
        coarser maps round up, TensorFlow "same" padding: 240 rows give 8 at stride 32).
    stride : int
        Output stride, 4 or 8.
    decoder : int
        Channels of the decoder.
    centre : bool
        Add a presence/centre channel per class (``forward_heads``).
    padding : {"tf", "symmetric"}
        The encoder's stride-2 padding: TensorFlow's "same" (default; the published network
        exactly) or symmetric (no padded copy before each stride-2 convolution; the ImageNet
        features nearly kept; measured 1.0-1.5x faster on the loaded CPU, not settled).
        Files written before this field existed are "tf".
    arch : str
        Always :data:`ARCH`; what the weights file's loader dispatches on.
    """

    classes: tuple[tuple[str, tuple[str, ...]], ...] = (("chair", CHAIR_KEYPOINTS),)
    input_size: tuple[int, int] = (320, 240)
    stride: int = 8
    decoder: int = 64
    centre: bool = True
    padding: str = "tf"
    arch: str = ARCH

    def __post_init__(self) -> None:
        cls = tuple((str(c), tuple(str(k) for k in kps)) for c, kps in self.classes)
        if not cls or any(not kps for _, kps in cls):
            raise ValueError(f"classes must name at least one class with keypoints, got {cls}")
        object.__setattr__(self, "classes", cls)
        object.__setattr__(self, "input_size", tuple(int(v) for v in self.input_size))
        if self.arch != ARCH:
            raise ValueError(f"arch must be {ARCH!r}, got {self.arch!r}")
        if self.padding not in ("symmetric", "tf"):
            raise ValueError(f"padding must be 'symmetric' or 'tf', got {self.padding!r}")
        if self.stride not in (4, 8):
            raise ValueError(f"stride must be 4 or 8, got {self.stride}")
        W, H = self.input_size
        if W % self.stride or H % self.stride or W < 64 or H < 64:
            raise ValueError(f"input_size must be multiples of the stride ({self.stride}), at least "
                             f"64, got {self.input_size}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["classes"] = [[c, list(k)] for c, k in self.classes]
        d["input_size"] = list(self.input_size)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> EfficientKeypointConfig:
        d = dict(d)
        d["classes"] = tuple((c, tuple(k)) for c, k in d["classes"])
        d.setdefault("padding", "tf")  # written before the field existed
        return cls(**d)


def _dw_block(c: int) -> nn.Sequential:
    """Depthwise-separable 3x3 convolution, BN, ReLU (cheap smoothing at full map size)."""
    return nn.Sequential(
        nn.Conv2d(c, c, 3, 1, 1, groups=c, bias=False),
        nn.Conv2d(c, c, 1, bias=False),
        nn.BatchNorm2d(c),
        nn.ReLU(inplace=True),
    )


class EfficientKeypointNet(nn.Module):
    """EfficientNet-Lite0 encoder, FPN decoder to stride ``config.stride``, sigmoid heads.

    Parameters
    ----------
    config : EfficientKeypointConfig
    pretrained : bool
        Start the encoder from the ImageNet weights of the ``perception`` extra (strictly
        loaded); False gives a randomly initialised encoder (what loading trained weights
        starts from: no package needed).
    """

    def __init__(self, config: EfficientKeypointConfig | None = None, pretrained: bool = False):
        super().__init__()
        self.config = config = config or EfficientKeypointConfig()
        self.encoder = efficientnet_lite0(pretrained=pretrained, num_classes=0,
                                          padding=config.padding)
        d = config.decoder
        # features used: strides 4 (only for a stride-4 output), 8, 16, 32
        self._levels = tuple(i for i, s in enumerate(FEATURE_STRIDES) if s >= config.stride)
        self.lateral = nn.ModuleList(nn.Conv2d(FEATURE_CHANNELS[i], d, 1) for i in self._levels)
        self.top = nn.Sequential(  # context at stride 32 before it is spread downwards
            nn.Conv2d(d, d, 3, 1, 1, bias=False), nn.BatchNorm2d(d), nn.ReLU(inplace=True)
        )
        self.smooth = nn.Sequential(_dw_block(d), _dw_block(d))
        self.head = nn.Conv2d(d, config.num_channels, 1)
        prior = -math.log((1 - 0.01) / 0.01)  # low prior everywhere, as CenterNet
        nn.init.constant_(self.head.bias, prior)
        self.centre_head = None
        if config.centre:
            self.centre_head = nn.Conv2d(d, len(config.classes), 1)
            nn.init.constant_(self.centre_head.bias, prior)
        # KeypointNet's input normalisation -> TensorFlow's, as one affine map
        a = 0.25 * 255.0 / STD_255
        b = (0.45 * 255.0 - MEAN_255) / STD_255
        self.register_buffer("_in_scale", torch.tensor(a), persistent=False)
        self.register_buffer("_in_shift", torch.tensor(b), persistent=False)

    normalise = staticmethod(KeypointNet.normalise)

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        """Decoder features ``[B, decoder, H / stride, W / stride]``."""
        feats = self.encoder.features(x * self._in_scale + self._in_shift)
        feats = [feats[i] for i in self._levels]
        p = self.top(self.lateral[-1](feats[-1]))
        for lat, f in zip(reversed(self.lateral[:-1]), reversed(feats[:-1]), strict=True):
            p = F.interpolate(p, size=f.shape[-2:], mode="nearest") + lat(f)
        return self.smooth(p)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.decode(x))

    def forward_heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Keypoint logits and centre logits (``None`` without ``config.centre``)."""
        p = self.decode(x)
        return self.head(p), (self.centre_head(p) if self.centre_head is not None else None)

    def channel_slice(self, cls: str) -> slice:
        """Output channels of one object class."""
        return KeypointNet.channel_slice(self, cls)

    def encoder_parameters(self):
        return self.encoder.parameters()

    def decoder_parameters(self):
        enc = {id(p) for p in self.encoder.parameters()}
        return [p for p in self.parameters() if id(p) not in enc]


@torch.no_grad()
def centre_heatmaps(detector, images, *, batch_size: int = 16):
    """Presence/centre maps of a v2 :class:`~seethrough_pgm.keypoints.detector.KeypointDetector`:
    one :class:`~seethrough_pgm.keypoints.maps.Heatmaps` per image with a ``"centre"`` channel
    per class (``classes`` names it), on the keypoint maps' grid and transform (the same
    letterbox). ``images`` as for ``detector.heatmaps``; one image gives one Heatmaps.

    Raises
    ------
    ValueError
        Where the detector's network has no centre head.
    """
    net = detector.model
    if getattr(net, "centre_head", None) is None:
        raise ValueError("this detector's network has no centre channel (a v2 network trained "
                         "with centre=True has)")
    single = not (isinstance(images, (list, tuple))
                  or (isinstance(images, np.ndarray) and images.ndim == 4))
    items = [images] if single else list(images)
    cfg = net.config
    out = []
    for s in range(0, len(items), batch_size):
        batch, geo = detector._prepare(items[s:s + batch_size])
        x = KeypointNet.normalise(batch).contiguous(memory_format=torch.channels_last)
        _, cl = net.forward_heads(x)
        maps = torch.sigmoid(cl).numpy()
        for b, (size, resized) in enumerate(geo):
            scale, offset = stride_transform(cfg.stride, size, resized)
            out.append(Heatmaps(np.ascontiguousarray(maps[b]), ("centre",) * len(cfg.classes),
                                size, cfg.stride, scale, offset, tuple(c for c, _ in cfg.classes)))
    return out[0] if single else out
