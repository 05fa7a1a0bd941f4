"""The observation and action of the mirrored state: the same moment on the track reflected left to right.

A track driven mirrored turns every left-hander into a right-hander. Under the reflection

    beams 0-18              reversed (the -90 degree beam reads what the +90 degree one did)
    speedY, angle, trackPos negated (m/s sideways, rad to the track axis, the side of the track)
    wheelSpinVel            left and right swapped (FL <-> FR, RL <-> RR)
    previous steer          negated
    opponent sectors        reversed (stage 2: sector i, [-180 + 10 i, -180 + 10 (i + 1)) degrees, becomes 35 - i),
                            their closing speeds with them
    preview                 curvature negated
    high-level command      keep_left and keep_right swapped, pass_left and pass_right
    action                  steer negated, accel-brake unchanged
    camera frames           flipped left to right (a camera student's ("camera", "rgb") and ("camera", "depth"))

and the rest (speedX, rpm, gear, the lap clock) stays. :func:`mirror_observation` applies it to any
:class:`racer.transforms.ObservationLayout`'s vector, batched; a distillation with ``loss.mirror=true`` adds
each labelled state's mirror image to its training data (:func:`mirror_labels`). The lap clock (indices 29 and
30) says where on which track a state is, which a mirror image contradicts: mirroring is for students without
it (``transforms.lap_clock=false``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from racer.keys import ACTION, CAMERA, DEPTH, EXPERT_PASS, LEARNER_ACTION, OBSERVATION, RGB
from racer.transforms.command import MIRRORED
from racer.transforms.observation import BEAMS, MOTION_COLUMNS, PREV_STEER_INDEX, SIZES, ObservationLayout

_NEGATED = (20, 21, 22, PREV_STEER_INDEX)  # speedY, angle, trackPos, previous steer
FRAME_KEYS = ((CAMERA, RGB), (CAMERA, DEPTH))
_WHEELS = {25: 26, 26: 25, 27: 28, 28: 27}  # wheelSpinVel FL, FR, RL, RR


def mirror_indices(layout: ObservationLayout) -> tuple[torch.Tensor, torch.Tensor]:
    """``(index, sign)`` over ``layout``'s values: the mirrored vector is ``obs[..., index] * sign``."""
    index = list(range(layout.size))
    sign = [1.0] * layout.size
    index[BEAMS] = reversed(index[BEAMS])
    for i, j in _WHEELS.items():
        index[i] = j
    for i in _NEGATED:
        sign[i] = -1.0
    first = SIZES[1]
    # the sectors' distances, then their closing speeds: each block reversed
    for width in [SIZES[2] - SIZES[1]] * (layout.stage == 2) + [MOTION_COLUMNS] * layout.opponent_motion:
        index[first : first + width] = reversed(range(first, first + width))
        first += width
    end = layout.size - layout.command_size  # the preview, then the command
    for i in range(end - len(layout.preview), end):
        sign[i] = -1.0
    names = layout.command_names  # the left and right commands trade places
    for k, name in enumerate(names):
        index[end + k] = end + names.index(MIRRORED.get(name, name))
    return torch.tensor(index), torch.tensor(sign)


def mirror_observation(observation: torch.Tensor, layout: ObservationLayout) -> torch.Tensor:
    """The observation of the mirrored state, ``batch + (layout.size,)``; ValueError when the sizes differ."""
    if observation.shape[-1] != layout.size:
        raise ValueError(f"an observation of {observation.shape[-1]} values is not one of the layout {layout} "
                         f"({layout.size} values)")  # fmt: skip
    index, sign = mirror_indices(layout)
    return observation[..., index] * sign.to(observation.dtype)


def mirror_action(action: torch.Tensor) -> torch.Tensor:
    """(steer, accel-brake) of the mirrored state: the steer negated, ``batch + (2,)``."""
    return action * torch.tensor([-1.0, 1.0], dtype=action.dtype)


def mirror_labels(data: TensorDictBase, layout: ObservationLayout) -> TensorDictBase:
    """A distillation's labelled states (``observation``, ``action`` and, where present, ``learner_action``, the
    expert's pass side ``expert_pass``, whose left and right swap, and a camera student's frames
    ``("camera", "rgb")`` and ``("camera", "depth")``, flipped left to right) mirrored: a new TensorDict of the
    same batch size."""
    out = data.clone()
    out.set(OBSERVATION, mirror_observation(data.get(OBSERVATION), layout))
    for key in (ACTION, LEARNER_ACTION):
        if key in data.keys():
            out.set(key, mirror_action(data.get(key)))
    if EXPERT_PASS in data.keys():
        out.set(EXPERT_PASS, -data.get(EXPERT_PASS))
    for key in FRAME_KEYS:  # a camera student's frames, batch + (H, W, C): columns right to left
        if key in data.keys(include_nested=True):
            out.set(key, data.get(key).flip(-2))
    return out
