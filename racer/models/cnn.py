"""Seed 003's CNN feature extractor for camera policies (Table 1), as one module.

    encoder = CnnEncoder((3, 50, 50))      # float images in [0, 1], batch + (3, 50, 50) -> batch + (512,)
    encoder.last_conv                      # the layer Grad-CAM reads (racer.explain.camera)

Layers (seed 003, Table 1; output shapes for a 50 x 50 input):

    Conv2d 32, 8x8, stride 2 + norm + ReLU    (32, 22, 22)
    Conv2d 64, 4x4, stride 2 + norm + ReLU    (64, 10, 10)
    Conv2d 64, 3x3, stride 1 + norm + ReLU    (64, 8, 8)
    Flatten                                   (4096)
    Linear 512 + norm + ReLU                  (512)

``norm`` (:data:`NORMS`): ``"group"`` (the default: GroupNorm of 8 groups after each convolution, LayerNorm after
the linear layer; statistics of each frame alone, so a policy acts the same on one frame of a collector as on a
batch of the learner), ``"batch"`` (the seed's BatchNorm: batch statistics in training mode, running ones in
evaluation mode; a PPO learner's log-probabilities then differ from the collector's), or ``"none"``.
Any leading batch dimensions are allowed; the input's last three are (channels, height, width).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["CNN_FEATURES", "CnnEncoder", "MIN_SIDE", "NORMS"]

CNN_FEATURES = 512
#: (out channels, kernel, stride) of the three convolutions (seed 003, Table 1).
CONVS = ((32, 8, 2), (64, 4, 2), (64, 3, 1))
NORMS = ("group", "batch", "none")
MIN_SIDE = 22  # pixels: the smallest side the three convolutions leave at least one pixel of


def _norm(kind: str, channels: int, conv: bool) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels) if conv else nn.BatchNorm1d(channels)
    if kind == "group":
        return nn.GroupNorm(8, channels) if conv else nn.LayerNorm(channels)
    return nn.Identity()


class CnnEncoder(nn.Module):
    """Images ``batch + in_shape`` (float, [0, 1]) -> features ``batch + (features,)``; see the module docstring.

    Args:
        in_shape: (channels, height, width) of an image; each side at least :data:`MIN_SIDE` pixels (what the
            three convolutions need).
        features: width of the output.
        norm: one of :data:`NORMS`.
    """

    def __init__(self, in_shape: tuple[int, int, int], features: int = CNN_FEATURES, norm: str = "group") -> None:
        super().__init__()
        if norm not in NORMS:
            raise ValueError(f"model.cnn_norm={norm!r}: choose one of {NORMS}")
        self.in_shape = tuple(int(v) for v in in_shape)
        c, h, w = self.in_shape
        layers: list[nn.Module] = []
        for out, kernel, stride in CONVS:
            layers += [nn.Conv2d(c, out, kernel, stride), _norm(norm, out, True), nn.ReLU()]
            c, h, w = out, (h - kernel) // stride + 1, (w - kernel) // stride + 1
            if h < 1 or w < 1:
                raise ValueError(f"an image of {tuple(in_shape)} is too small for seed 003's CNN: give each side at "
                                 f"least {MIN_SIDE} pixels (transforms.image=[H, W])")  # fmt: skip
        self.convs = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c * h * w, features), _norm(norm, features, False), nn.ReLU())
        self.features = features

    @property
    def last_conv(self) -> nn.Conv2d:
        """The last convolution (Grad-CAM's layer: its activations, before the norm and ReLU)."""
        return [m for m in self.convs if isinstance(m, nn.Conv2d)][-1]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if tuple(images.shape[-3:]) != self.in_shape:
            raise ValueError(f"the CNN takes images of {self.in_shape} (channels, height, width); got "
                             f"{tuple(images.shape)}")  # fmt: skip
        batch = images.shape[:-3]
        out = self.head(self.convs(images.reshape(-1, *self.in_shape)))
        return out.reshape(*batch, self.features)
