"""Supersampling of the camera's frame: the mean of each ``factor x factor`` block of pixels.

    ToTensorImage(in_keys=[("camera", "rgb")], out_keys=["image"])   # uint8 (150, 150, 3) -> float (3, 150, 150)
    ImagePool(3)                                                      # "image": (3, 150, 150) -> (3, 50, 50)

TORCS renders without anti-aliasing, so a line a pixel wide in a 150 x 150 frame (a track's edge line, a kerb)
is in a 50 x 50 frame of the same view whole or not at all, by where it falls on the pixel grid. The frame
rendered ``factor`` times larger and averaged down keeps such a line as a partial shade of its pixel, while
the CNN reads the same size as before (its cost unchanged; what the larger frame costs TORCS: docs/results.md).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torchrl.data import TensorSpec
from torchrl.envs.transforms import ObservationTransform
from torchrl.envs.transforms.transforms import _apply_to_composite

from racer.keys import IMAGE

__all__ = ["ImagePool", "check_factor", "pooled_shape"]


def check_factor(factor) -> int:
    """``factor`` as an int; ValueError naming it unless it is an integer >= 1."""
    if int(factor) != factor or factor < 1:
        raise ValueError(f"transforms.image_pool={factor}: give the block side in pixels, an integer >= 1")
    return int(factor)


def pooled_shape(shape: tuple[int, ...], factor: int) -> tuple[int, ...]:
    """``shape`` (``... + (C, H, W)``) after pooling by ``factor``; ValueError when a side is not a multiple of it."""
    *lead, h, w = shape
    if h % factor or w % factor:
        raise ValueError(f"transforms.image_pool={factor} does not divide the camera's {w} x {h} frame: "
                         f"give env.camera.width and height multiples of {factor}")  # fmt: skip
    return (*lead, h // factor, w // factor)


class ImagePool(ObservationTransform):
    """``"image"`` float ``batch + (C, H, W)`` -> ``batch + (C, H / factor, W / factor)``: each output pixel the
    mean of a ``factor x factor`` block (units and range kept: [0, 1] in, [0, 1] out).

    Args:
        factor: the block's side, >= 1; both sides of the image must be multiples of it.
        in_keys: the images to pool (default ``["image"]``), pooled in place.
    """

    def __init__(self, factor: int, in_keys: list | None = None) -> None:
        in_keys = list(in_keys or [IMAGE])
        super().__init__(in_keys=in_keys, out_keys=list(in_keys))
        self.factor = check_factor(factor)

    def _apply_transform(self, image: torch.Tensor) -> torch.Tensor:
        if self.factor == 1:
            return image
        out = pooled_shape(tuple(image.shape), self.factor)
        flat = image.reshape(-1, *image.shape[-3:])
        return F.avg_pool2d(flat, self.factor).reshape(out)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    @_apply_to_composite
    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        shape = pooled_shape(tuple(observation_spec.shape), self.factor)
        space = observation_spec.space
        low = space.low.reshape(-1)[0].item()
        high = space.high.reshape(-1)[0].item()
        return type(observation_spec)(low, high, shape=shape, dtype=observation_spec.dtype,
                                      device=observation_spec.device)  # fmt: skip
