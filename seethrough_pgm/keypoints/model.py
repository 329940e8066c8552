"""A small ResNet-style encoder-decoder that predicts one keypoint map per channel.

The paper fine-tuned a ResNet-50 variant; nothing pretrained can be had here, so this is a
ResNet sized to train from scratch on a CPU: a strided stem convolution, basic residual blocks
in four stages (strides 4, 8, 16, 32), a feature-pyramid decoder back to stride 4, and a
sigmoid head with one channel per keypoint of every object class it serves. Skipping the
full-width stride-2 stage of a ResNet halves the cost; the stride-32 stage sees the whole
160x120 input, which is what lets it respond to keypoints hidden behind other furniture.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.nn import functional as F

from seethrough_pgm.objects import models as _models

__all__ = ["KeypointNet", "ModelConfig", "CHAIR_KEYPOINTS", "TABLE_KEYPOINTS"]

# One definition of the keypoint names, owned by the synthetic world.
CHAIR_KEYPOINTS: tuple[str, ...] = _models.CHAIR8
TABLE_KEYPOINTS: tuple[str, ...] = _models.TABLE_KEYPOINTS


class ClassChannels:
    """Output channels of a network config whose ``classes`` are ``((name, keypoints), ...)``."""

    @property
    def channels(self) -> tuple[str, ...]:
        """Keypoint name per output channel."""
        return tuple(k for _, kps in self.classes for k in kps)

    @property
    def channel_classes(self) -> tuple[str, ...]:
        """Object class per output channel."""
        return tuple(c for c, kps in self.classes for _ in kps)

    @property
    def num_channels(self) -> int:
        return len(self.channels)


@dataclass(frozen=True)
class ModelConfig(ClassChannels):
    """Architecture and output layout of a :class:`KeypointNet`.

    Attributes
    ----------
    classes : tuple of (class name, tuple of keypoint names)
        The object classes served, in channel order; channel count = total keypoints.
    widths : tuple of int
        Channels of the stem and the four stages.
    blocks : tuple of int
        Residual blocks per stage.
    decoder : int
        Channels of the decoder.
    input_size : (W, H)
        The size images are resized (and padded) to before the network.
    """

    classes: tuple[tuple[str, tuple[str, ...]], ...] = (("chair", CHAIR_KEYPOINTS),)
    widths: tuple[int, ...] = (16, 32, 64, 128, 160)
    blocks: tuple[int, ...] = (1, 2, 2, 2)
    decoder: int = 48
    input_size: tuple[int, int] = (160, 120)
    stride: int = field(default=4)

    def __post_init__(self) -> None:
        cls = tuple((str(c), tuple(str(k) for k in kps)) for c, kps in self.classes)
        if not cls or any(not kps for _, kps in cls):
            raise ValueError(f"classes must name at least one class with keypoints, got {cls}")
        object.__setattr__(self, "classes", cls)
        object.__setattr__(self, "widths", tuple(int(v) for v in self.widths))
        object.__setattr__(self, "blocks", tuple(int(v) for v in self.blocks))
        object.__setattr__(self, "input_size", tuple(int(v) for v in self.input_size))
        if len(self.widths) != 5 or len(self.blocks) != 4:
            raise ValueError("widths needs 5 entries (stem + 4 stages), blocks 4")
        if self.stride != 4:
            raise ValueError(f"only output stride 4 is implemented, got {self.stride}")
        W, H = self.input_size
        if W % 4 or H % 4 or W < 32 or H < 32:
            raise ValueError(
                f"input_size must be multiples of 4, at least 32, got {self.input_size}"
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["classes"] = [[c, list(k)] for c, k in self.classes]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        d = dict(d)
        d["classes"] = tuple((c, tuple(k)) for c, k in d["classes"])
        return cls(**d)


class _Block(nn.Module):
    """Basic residual block (two 3x3 convolutions), projection shortcut when shapes change."""

    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.b1 = nn.BatchNorm2d(cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.b2 = nn.BatchNorm2d(cout)
        self.short = None
        if stride != 1 or cin != cout:
            self.short = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.b1(self.c1(x)), inplace=True)
        y = self.b2(self.c2(y))
        s = x if self.short is None else self.short(x)
        return F.relu(y + s, inplace=True)


def _stage(cin: int, cout: int, n: int, stride: int) -> nn.Sequential:
    return nn.Sequential(_Block(cin, cout, stride), *[_Block(cout, cout, 1) for _ in range(n - 1)])


class KeypointNet(nn.Module):
    """ResNet-style encoder (strides 4-32) with an FPN decoder to stride-4 keypoint maps.

    ``forward`` takes float images ``[B, 3, H, W]`` normalised to roughly zero mean, unit
    variance (see :meth:`normalise`) and returns logits ``[B, C, H/4, W/4]``; apply a sigmoid
    for maps in (0, 1).
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or ModelConfig()
        w, b, d = config.widths, config.blocks, config.decoder
        self.stem = nn.Sequential(
            nn.Conv2d(3, w[0], 3, 2, 1, bias=False), nn.BatchNorm2d(w[0]), nn.ReLU(inplace=True)
        )
        self.s1 = _stage(w[0], w[1], b[0], 2)  # stride 4
        self.s2 = _stage(w[1], w[2], b[1], 2)  # stride 8
        self.s3 = _stage(w[2], w[3], b[2], 2)  # stride 16
        self.s4 = _stage(w[3], w[4], b[3], 2)  # stride 32
        self.lat4 = nn.Conv2d(w[4], d, 1)
        self.lat3 = nn.Conv2d(w[3], d, 1)
        self.lat2 = nn.Conv2d(w[2], d, 1)
        self.lat1 = nn.Conv2d(w[1], d, 1)
        self.smooth = nn.Sequential(
            nn.Conv2d(d, d, 3, 1, 1, bias=False), nn.BatchNorm2d(d), nn.ReLU(inplace=True)
        )
        self.head = nn.Conv2d(d, config.num_channels, 1)
        # Start from a low prior on every pixel (as CenterNet): stabilises the focal loss.
        nn.init.constant_(self.head.bias, -math.log((1 - 0.01) / 0.01))

    MEAN = (0.45, 0.45, 0.45)
    STD = (0.25, 0.25, 0.25)

    @classmethod
    def normalise(cls, images: torch.Tensor) -> torch.Tensor:
        """uint8 or [0, 1] float images ``[B, 3, H, W]`` to network input."""
        x = images.float()
        if images.dtype == torch.uint8:
            x = x / 255.0
        mean = torch.tensor(cls.MEAN, dtype=x.dtype).view(1, 3, 1, 1)
        std = torch.tensor(cls.STD, dtype=x.dtype).view(1, 3, 1, 1)
        return (x - mean) / std

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f1 = self.s1(self.stem(x))
        f2 = self.s2(f1)
        f3 = self.s3(f2)
        f4 = self.s4(f3)
        p = self.lat4(f4)
        p = F.interpolate(p, size=f3.shape[-2:], mode="nearest") + self.lat3(f3)
        p = F.interpolate(p, size=f2.shape[-2:], mode="nearest") + self.lat2(f2)
        p = F.interpolate(p, size=f1.shape[-2:], mode="nearest") + self.lat1(f1)
        return self.head(self.smooth(p))

    def channel_slice(self, cls: str) -> slice:
        """Output channels of one object class."""
        start = 0
        for c, kps in self.config.classes:
            if c == cls:
                return slice(start, start + len(kps))
            start += len(kps)
        raise KeyError(f"class {cls!r} not served; have {[c for c, _ in self.config.classes]}")


def count_parameters(model: nn.Module, names: Sequence[str] | None = None) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


#: Architectures a weights file may name in its config's ``arch`` (no ``arch``: KeypointNet).
#: Values: "module:Network:Config", imported only when asked for.
ARCHITECTURES: dict[str, str] = {
    "keypointnet": "seethrough_pgm.keypoints.model:KeypointNet:ModelConfig",
    "efficientnet_lite0_fpn": (
        "seethrough_pgm.keypoints.model_v2:EfficientKeypointNet:EfficientKeypointConfig"
    ),
}


def _architecture(arch: str):
    if arch not in ARCHITECTURES:
        raise ValueError(f"unknown keypoint network architecture {arch!r}; known: "
                         f"{', '.join(sorted(ARCHITECTURES))}")
    mod, net, cfg = ARCHITECTURES[arch].split(":")
    m = importlib.import_module(mod)
    return getattr(m, net), getattr(m, cfg)


def config_from_dict(d: dict):
    """The architecture config recorded in a weights file (``arch`` picks its class; files
    without one are :class:`ModelConfig`), so new architectures ship as weights, not code."""
    _, cfg = _architecture(str(d.get("arch", "keypointnet")))
    return cfg.from_dict({k: v for k, v in d.items() if not (cfg is ModelConfig and k == "arch")})


def build_model(config) -> nn.Module:
    """An untrained network of ``config``'s architecture (no pretrained weights are read)."""
    net, _ = _architecture(str(getattr(config, "arch", "keypointnet")))
    return net(config)
