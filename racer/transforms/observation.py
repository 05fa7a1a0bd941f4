"""The policy's observation vector from raw SCR fields (seed 004, Table 1).

Stage 1 (32 values, index by index):

    0-18   track (19 beams)         / 200, clip [0, 1]   (a -1 beam reads 0)
    19, 20 speedX, speedY (km/h)    / 300
    21     angle (rad)              / pi
    22     trackPos                 clip [-1, 1]
    23     rpm (SCR field)          / 10^4, clip [0, 1]
    24     gear                     / 7
    25-28  wheelSpinVel (rad/s)     / 100
    29     distFromStart (m)        / track_length (3,602 as in the seed)
    30     curLapTime (s)           / 120
    31     previous steering command, identity

Stage 2 appends the 36 opponent sectors / 200 (68 values). Index 31 is kept by
the transform from the last command it saw (0 after a reset).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from racer.keys import COMMAND, SCR

OBSERVATION = "observation"
PREV_STEER_INDEX = 31
SIZES = {1: 32, 2: 68}


def observation_vector(scr: TensorDictBase, prev_steer: torch.Tensor, stage: int = 1, track_length: float = 3602.0):
    """Table 1's vector, shape ``batch + (32,)`` (stage 1) or ``batch + (68,)`` (stage 2), float32.

    ``scr`` holds the raw fields (each ``batch + (n,)``); ``prev_steer`` is ``batch + (1,)``.
    """
    parts = [
        (scr.get("track") / 200.0).clamp(0.0, 1.0),
        scr.get("speedX") / 300.0,
        scr.get("speedY") / 300.0,
        scr.get("angle") / math.pi,
        scr.get("trackPos").clamp(-1.0, 1.0),
        (scr.get("rpm") / 1e4).clamp(0.0, 1.0),
        scr.get("gear") / 7.0,
        scr.get("wheelSpinVel") / 100.0,
        scr.get("distFromStart") / track_length,
        scr.get("curLapTime") / 120.0,
        prev_steer.to(torch.float32),
    ]
    if stage == 2:
        parts.append(scr.get("opponents") / 200.0)
    return torch.cat(parts, dim=-1).to(torch.float32)


class ObservationVector(Transform):
    """Writes ``"observation"`` (Table 1, stage 1 or 2) from ``("scr", ...)`` on every reset and step.

    Args:
        stage: 1 (32 values) or 2 (68, with opponents).
        track_length: m, the scale of index 29.
        steer_key: where the previous step's steering command is read (the
            command the env was sent, after the driving aids).
    """

    def __init__(self, stage: int = 1, track_length: float = 3602.0, steer_key=(COMMAND, "steer")) -> None:
        if stage not in SIZES:
            raise ValueError(f"stage={stage}: Table 1 defines stage 1 (32 values) and stage 2 (68)")
        super().__init__(in_keys=[SCR], out_keys=[OBSERVATION])
        self.stage, self.track_length, self.steer_key = stage, track_length, steer_key

    def _vector(self, scr: TensorDictBase, prev_steer: torch.Tensor) -> torch.Tensor:
        return observation_vector(scr, prev_steer, self.stage, self.track_length)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        scr = tensordict_reset.get(SCR)
        zero = torch.zeros(scr.batch_size + (1,))
        tensordict_reset.set(OBSERVATION, self._vector(scr, zero))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        steer = tensordict.get(self.steer_key, None)
        if steer is None:
            raise KeyError(f"ObservationVector reads the last steering command at {self.steer_key}; it is missing")
        next_tensordict.set(OBSERVATION, self._vector(next_tensordict.get(SCR), steer))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        observation_spec[OBSERVATION] = Unbounded(shape=batch + (SIZES[self.stage],), dtype=torch.float32)
        return observation_spec
