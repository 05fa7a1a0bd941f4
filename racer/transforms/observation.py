"""The policy's observation vector from raw SCR fields (seed 004, Table 1).

Stage 1 (32 values, index by index):

    0-18   track (19 beams)         / 200, clip [0, 1]   (a -1 beam reads 0)
    19, 20 speedX, speedY (km/h)    / 300
    21     angle (rad)              / pi
    22     trackPos                 clip [-1, 1]
    23     rpm (SCR field, see protocol.SCR_RPM_PER_RPM) / 10^4, clip [0, 1]
    24     gear                     / 7
    25-28  wheelSpinVel (rad/s)     / 100
    29     distFromStart (m)        / track_length (m, the env's ``"track_length"``)
    30     curLapTime (s)           / 120
    31     previous steering command: the steer the env reports as ``"sent"``
           by the step that led here (0 after a reset)

Stage 2 appends the 36 opponent sectors / 200 (68 values). With
``lap_clock=False`` indices 29 and 30 read 0: a student of several tracks then
cannot tell them apart by where and when it is on the lap, and must read the
track from its sensors (and the track preview). The vector is a function of
one env output alone: the transform keeps no state.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from racer.keys import OBSERVATION, SCR, SENT, TRACK_LENGTH

PREV_STEER_INDEX = 31
SIZES = {1: 32, 2: 68}
BEAMS = slice(0, 19)  # the 19 range finders' indices


def observation_names(stage: int = 1, preview=()) -> list[str]:
    """One name per value of the observation (the table above; a preview's values after Table 1's)."""
    from racer.envs.torcs.protocol import DEFAULT_ANGLES

    names = [f"track[{a:+d}]" for a in DEFAULT_ANGLES]
    names += ["speedX", "speedY", "angle", "trackPos", "rpm", "gear", *(f"wheelSpinVel[{i}]" for i in range(4)),
              "distFromStart", "curLapTime", "prev_steer"]  # fmt: skip
    if stage == 2:
        names += [f"opponents[{i}]" for i in range(36)]
    return names + [f"preview[{d:g} m]" for d in preview]
_SENT_STEER = slice(2, 3)  # steer in the env's "sent" command (accel, brake, steer, clutch, gear)


def observation_vector(scr: TensorDictBase, prev_steer: torch.Tensor, track_length, stage: int = 1,
                       lap_clock: bool = True) -> torch.Tensor:  # fmt: skip
    """Table 1's vector, shape ``batch + (32,)`` (stage 1) or ``batch + (68,)`` (stage 2), float32.

    ``scr`` holds the raw fields (each ``batch + (n,)``); ``prev_steer`` is ``batch + (1,)``;
    ``track_length`` (m) a float or a ``batch + (1,)`` tensor; ``lap_clock=False`` zeroes indices 29 and 30.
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
        *_lap_clock(scr, track_length, lap_clock),
        prev_steer.to(torch.float32),
    ]
    if stage == 2:
        parts.append(scr.get("opponents") / 200.0)
    return torch.cat(parts, dim=-1).to(torch.float32)


def _lap_clock(scr: TensorDictBase, track_length, on: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices 29 and 30: distFromStart / track_length and curLapTime / 120, or zeros."""
    s, t = scr.get("distFromStart"), scr.get("curLapTime")
    if not on:
        return torch.zeros_like(s), torch.zeros_like(t)
    return s / track_length, t / 120.0


class ObservationVector(Transform):
    """Writes ``"observation"`` (Table 1, stage 1 or 2) on every reset and step.

    Reads ``("scr", ...)``, ``"sent"`` (its steer is index 31) and
    ``"track_length"`` (m, the scale of index 29) of the same env output.

    Args:
        stage: 1 (32 values) or 2 (68, with opponents).
        lap_clock: False writes 0 at indices 29 and 30 (where and when on the lap).
    """

    def __init__(self, stage: int = 1, lap_clock: bool = True) -> None:
        if stage not in SIZES:
            raise ValueError(f"stage={stage}: Table 1 defines stage 1 (32 values) and stage 2 (68)")
        super().__init__(in_keys=[SCR, SENT, TRACK_LENGTH], out_keys=[OBSERVATION])
        self.stage, self.lap_clock = stage, lap_clock

    def _write(self, out: TensorDictBase) -> TensorDictBase:
        steer = out.get(SENT)[..., _SENT_STEER]
        return out.set(OBSERVATION, observation_vector(out.get(SCR), steer, out.get(TRACK_LENGTH), self.stage,
                                                       self.lap_clock))  # fmt: skip

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        observation_spec[OBSERVATION] = Unbounded(shape=batch + (SIZES[self.stage],), dtype=torch.float32)
        return observation_spec
