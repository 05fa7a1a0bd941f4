"""Grad-CAM on camera frames and seed 003's weighted spatial deviance over the image's columns.

    f, layer, rgb = image_function(policy)                        # a camera PPO run's or a camera student's
    maps = grad_cam(f, layer, images, component=0, context=obs)   # (n, H, W), >= 0: where the action looked
    w = column_weights(maps)                                      # (n, W), each frame's summing to 1
    ref = track_column(angle, width=W, height=H, fovy=VIEWS["chase"].fovy)   # (n,) px: the track's heading
    dev = spatial_deviance(w, ref)                                # (n,) px: sum_j w_j |j - j_ref|
    write_strip("gradcam.png", images[:, rgb], maps)              # frames over their heatmaps, side by side
    input_reliance(f, images, obs)       # {"frames", "vector", "spread"}: how far the action moves on others' inputs

:func:`grad_cam` is Captum's LayerGradCam on the given convolution: the action component's gradients averaged
over each feature map's positions weight the maps (``alpha_k = mean_ij dy/dA_ij^k``), their weighted sum through
a ReLU is the map (seed 003, Eq. 5), upsampled bilinearly to the image. Seed 003 measures the deviance of the
heatmap from an obstacle's column; on a racing track the feature that matters for the steer is where the track
heads, so the reference column is the track axis's direction in the image: the SCR ``angle`` (the track's
direction relative to the car's heading, rad, positive to the left) through a pinhole camera of the view's
vertical field of view. A chase view looks along the car's smoothed heading, so the column is the direction
the car points within a few degrees.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import nn

from racer.atomic import atomic_path

__all__ = ["actions", "column_weights", "grad_cam", "image_function", "input_reliance", "policy_frames",
           "spatial_deviance", "track_column", "write_strip"]


def image_function(policy) -> tuple[Callable[[torch.Tensor, torch.Tensor], torch.Tensor], nn.Module, slice]:
    """The differentiable map ``(images (n, C, H, W), observations (n, obs_dim)) -> action (n, act_dim)`` of a
    camera policy, its CNN's last convolution, and the channels of the newest RGB frame in its images (what
    :func:`write_strip` shows).

    The policy is a :class:`racer.training.run_policy.RunPolicy` of a camera PPO run (or its actor; images:
    the ``"image"`` entry, frames stacked on the channels, the newest last; the observation is not read) or a
    :class:`racer.models.student.StudentPolicy` of a camera student (images:
    :meth:`racer.models.CameraStudent.frames`, RGB first; observations: what it reads besides). :func:`policy_frames`
    gives one tick's images.

    Raises:
        ValueError: the policy has no CNN.
    """
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from racer.keys import ACTION, IMAGE
    from racer.models.cnn import CnnEncoder

    student = _camera_student(policy)
    if student is not None:
        return student.act, student.encoder.last_conv, slice(0, 3)
    actor = getattr(policy, "actor", policy)
    encoder = next((m for m in actor.modules() if isinstance(m, CnnEncoder)), None)
    if encoder is None:
        raise ValueError("the policy has no CNN: Grad-CAM on frames explains a camera policy (a camera student of "
                         "+exp=dagger_camera, a run of +exp=ppo_steer_camera)")  # fmt: skip

    def f(images: torch.Tensor, observation: torch.Tensor | None = None) -> torch.Tensor:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return actor(TensorDict({IMAGE: images}, batch_size=images.shape[:1]))[ACTION]

    return f, encoder.last_conv, slice(-3, None)


def _camera_student(policy):
    """The :class:`racer.models.CameraStudent` that ``policy`` (a StudentPolicy) runs, else None."""
    from racer.models.camera_student import CameraStudent

    student = getattr(policy, "model", None)
    return student if isinstance(student, CameraStudent) else None


def policy_frames(policy, td) -> torch.Tensor:
    """One tick's images ``(C, H, W)`` as :func:`image_function`'s map takes them, from the policy's input ``td``."""
    from racer.keys import IMAGE
    from racer.models.student import student_inputs

    student = _camera_student(policy)
    if student is not None:
        return student.frames(*student_inputs(student, td)[1:])
    return td.get(IMAGE).clone()


def actions(f: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], images: torch.Tensor, context: torch.Tensor,
            component: int = 0, batch_size: int = 256) -> torch.Tensor:  # fmt: skip
    """``(n,)``: action ``component`` of :func:`image_function`'s map on each image and its context, without
    gradients, ``batch_size`` at a time."""
    with torch.no_grad():
        return torch.cat([f(x, c)[:, component] for x, c in zip(images.split(batch_size), context.split(batch_size))])


def grad_cam(f: Callable[..., torch.Tensor], layer: nn.Module, images: torch.Tensor, component: int = 0,
             batch_size: int = 64, context: torch.Tensor | None = None) -> torch.Tensor:  # fmt: skip
    """Grad-CAM maps ``(n, H, W)`` (ReLU'd, at the images' size) of action ``component`` of ``f`` (images
    ``(n, C, H, W)`` -> actions ``(n, act_dim)``) on ``layer``'s output; ``context`` ``(n, ...)``, when given, is
    ``f``'s second argument (a camera student's observation vectors), each image's own."""
    from captum.attr import LayerAttribution, LayerGradCam

    from racer.explain import component_of

    if images.ndim != 4:
        raise ValueError(f"images must be (frames, channels, height, width); got shape {tuple(images.shape)}")
    if context is not None and len(context) != len(images):
        raise ValueError(f"context holds {len(context)} rows for {len(images)} images: give one per image")
    cam = LayerGradCam(component_of(f, component), layer)
    chunks = images.detach().to(torch.float32).split(batch_size)
    extra = context.detach().split(batch_size) if context is not None else [None] * len(chunks)
    maps = []
    for chunk, more in zip(chunks, extra):
        with torch.enable_grad():
            a = cam.attribute(chunk, additional_forward_args=None if more is None else (more,), relu_attributions=True)
        maps.append(LayerAttribution.interpolate(a.detach(), tuple(images.shape[-2:]), "bilinear")[:, 0])
    return torch.cat(maps).clamp_min(0.0)


def column_weights(maps: torch.Tensor | np.ndarray) -> np.ndarray:
    """``(n, W)``: each map's activation summed over its rows and normalised to 1 (NaN where a map is all 0)."""
    cols = np.asarray(maps, dtype=np.float64).sum(axis=1)
    total = cols.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, cols / total, np.nan)


def track_column(angle: np.ndarray | float, width: int, height: int, fovy: float) -> np.ndarray:
    """px: the column (0 = left edge, fractional) where a direction ``angle`` rad to the left of the camera's
    axis falls in a ``width`` x ``height`` pinhole image of vertical field of view ``fovy`` deg; clipped to the
    image."""
    focal = (height / 2) / math.tan(math.radians(fovy) / 2)  # px, square pixels
    col = width / 2 - focal * np.tan(np.clip(np.asarray(angle, dtype=np.float64), -1.5, 1.5)) - 0.5
    return np.clip(col, 0.0, width - 1.0)


def spatial_deviance(weights: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``(n,)`` px: seed 003's weighted spatial deviance on columns, ``sum_j w_j |j - j_ref|``."""
    w = np.asarray(weights, dtype=np.float64)
    cols = np.arange(w.shape[1], dtype=np.float64)
    return np.sum(w * np.abs(cols[None, :] - np.asarray(reference, dtype=np.float64)[:, None]), axis=1)


def input_reliance(f: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], images: torch.Tensor,
                   context: torch.Tensor, component: int = 0, seed: int = 0, batch_size: int = 256,
                   base: torch.Tensor | None = None) -> dict:  # fmt: skip
    """What action ``component`` of ``f`` (:func:`image_function`'s map) reads: the mean absolute change of the
    action (its own units) when each tick's images are another tick's (a seeded permutation of the ``n`` ticks,
    each tick's ``context`` kept) and when its context is another tick's (the images kept), beside the action's
    standard deviation over the ticks. A student of frames and a vector that steers by the vector alone moves
    ``0`` with the frames permuted.

    ``base``: the unpermuted :func:`actions`, when the caller has them already.

    Returns:
        ``{"frames": float, "vector": float, "spread": float}``.
    """
    perm = torch.randperm(len(images), generator=torch.Generator().manual_seed(seed))
    if base is None:
        base = actions(f, images, context, component, batch_size)
    moved = {"frames": actions(f, images[perm], context, component, batch_size),
             "vector": actions(f, images, context[perm], component, batch_size)}  # fmt: skip
    return {**{k: float((a - base).abs().mean()) for k, a in moved.items()}, "spread": float(base.std())}


def write_strip(path: Path, images: torch.Tensor, maps: torch.Tensor, columns: np.ndarray | None = None,
                scale: int = 3) -> Path:  # fmt: skip
    """A PNG of the frames (``(n, 3, H, W)`` in [0, 1]) in a row over the same frames with their heatmaps
    (``(n, H, W)``) laid on in red, ``scale`` times enlarged; ``columns`` (n,) marks each frame's reference
    column in green. Returns the path."""
    from PIL import Image

    imgs = images.detach().clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy()
    heat = maps.detach().cpu().numpy()
    peak = heat.reshape(len(heat), -1).max(axis=1).clip(min=1e-12)[:, None, None]
    heat = heat / peak
    over = imgs * 0.5
    over[..., 0] = np.clip(over[..., 0] + heat, 0, 1)
    if columns is not None:
        for k, c in enumerate(np.round(columns).astype(int)):
            over[k, :, c] = (0.0, 1.0, 0.0)
    rows = np.concatenate([np.concatenate(list(imgs), axis=1), np.concatenate(list(over), axis=1)], axis=0)
    picture = Image.fromarray((rows * 255).astype(np.uint8))
    picture = picture.resize((picture.width * scale, picture.height * scale), Image.NEAREST)
    with atomic_path(Path(path)) as tmp:
        picture.save(tmp, format="PNG")
    return Path(path)
