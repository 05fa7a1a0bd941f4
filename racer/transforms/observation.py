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

Stage 2 appends the 36 opponent sectors (68 values): each sector's distance d
(m, 200 with nobody in range) as Table 1 gives it, d / 200
(``opponent_encoding="linear"``), or as ``1 - ln(1 + d) / ln(201)``
(``"log"``, racer's own: 0 with nobody in range, 1 touching), which spreads
the near field where traffic is decided (5 m and 6 m differ by 0.03 instead
of 0.005). With
``lap_clock=False`` indices 29 and 30 read 0: a student of several tracks then
cannot tell them apart by where and when it is on the lap, and must read the
track from its sensors (and the track preview). The vector is a function of
one env output alone: the transform keeps no state. After it (stage 2,
``opponent_motion=True``) :class:`racer.transforms.opponent_motion.OpponentMotion`
may append the sectors' closing speeds, then a track preview its values and last
the one-hot high-level command (``commands=True``:
:class:`racer.transforms.command.CommandTransform`, one value per command of
:data:`racer.transforms.command.COMMANDS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from racer.keys import OBSERVATION, SCR, SENT, TRACK_LENGTH
from racer.protocol import DEFAULT_ANGLES, OPPONENT_RANGE, SENSORS
from racer.transforms.command import COMMAND_SETS, check_command_set
from racer.transforms.preview import check_preview

PREV_STEER_INDEX = 31
SIZES = {1: 32, 2: 68}
MOTION_COLUMNS = 36  # the opponent sectors' closing speeds (racer.transforms.opponent_motion), one per sector
BEAMS = slice(0, 19)  # the 19 range finders' indices
OPPONENT_ENCODINGS = ("linear", "log")  # how a stage-2 observation carries the sectors' distances
_LOG_RANGE = math.log1p(OPPONENT_RANGE)
_SENT_STEER = slice(2, 3)  # steer in the env's "sent" command (accel, brake, steer, clutch, gear)

#: Indices 0-28 of Table 1 in order: (SCR field, divisor, clip after dividing or None).
SCALED_FIELDS = (
    ("track", 200.0, (0.0, 1.0)),
    ("speedX", 300.0, None),
    ("speedY", 300.0, None),
    ("angle", math.pi, None),
    ("trackPos", 1.0, (-1.0, 1.0)),
    ("rpm", 1e4, (0.0, 1.0)),
    ("gear", 7.0, None),
    ("wheelSpinVel", 100.0, None),
)
LAP_TIME_SCALE = 120.0  # s, index 30's divisor


def check_opponent_encoding(encoding: str) -> str:
    if encoding not in OPPONENT_ENCODINGS:
        raise ValueError(f"opponent_encoding={encoding!r}: choose one of {OPPONENT_ENCODINGS}")
    return encoding


def encode_opponents(distance: torch.Tensor, encoding: str = "linear") -> torch.Tensor:
    """The observation's values of the sectors' distances (m) under ``encoding`` (module docstring)."""
    if check_opponent_encoding(encoding) == "linear":
        return distance / OPPONENT_RANGE
    return (1.0 - torch.log1p(distance.clamp(0.0, OPPONENT_RANGE)) / _LOG_RANGE).clamp(0.0, 1.0)


def opponent_distance(values: torch.Tensor, encoding: str = "linear") -> torch.Tensor:
    """The sectors' distances (m) from their observation values: the inverse of :func:`encode_opponents`."""
    if check_opponent_encoding(encoding) == "linear":
        return values * OPPONENT_RANGE
    return torch.expm1((1.0 - values) * _LOG_RANGE)


def check_layout_commands(commands) -> str:
    """A layout's command set: ``""`` (False or None: none), a key of
    :data:`racer.transforms.command.COMMAND_SETS`, or True for ``"road"`` (older checkpoints)."""
    if commands is True:
        return "road"
    if not commands:
        return ""
    check_command_set(commands)
    return str(commands)


def check_opponent_motion(stage: int, opponent_motion: bool) -> bool:
    if opponent_motion and stage != 2:
        raise ValueError(f"opponent_motion=true at stage {stage}: the opponent sectors' motion needs their "
                         "distances, set transforms.stage=2 (or opponent_motion=false)")  # fmt: skip
    return bool(opponent_motion)


@dataclass(frozen=True)
class ObservationLayout:
    """What a policy's ``"observation"`` holds, value by value: the one description a network, its checkpoint, a
    run's configuration and an evaluation share.

    In order: Table 1's ``stage`` (1: 32 values, 2: 68 with the opponent sectors), the sectors' closing speeds
    (36, stage 2 with ``opponent_motion``: :class:`racer.transforms.opponent_motion.OpponentMotion`), one
    curvature per ``preview`` distance (m ahead: :class:`racer.transforms.preview.TrackPreview`) and, with
    ``commands`` (a set of :data:`racer.transforms.command.COMMAND_SETS`, ``""`` for none), the high-level command's
    one-hot (3: :class:`racer.transforms.command.CommandTransform`; True, as older checkpoints store it, reads as
    ``"road"``). ``lap_clock``
    False writes 0 at indices 29 and 30; ``opponent_encoding`` is how stage 2 carries the sectors' distances
    (:func:`encode_opponents`). A bad value raises ValueError naming it.
    """

    stage: int = 1
    preview: tuple[float, ...] = ()
    lap_clock: bool = True
    opponent_encoding: str = "linear"
    opponent_motion: bool = False
    commands: str = ""

    def __post_init__(self) -> None:
        if self.stage not in SIZES:
            raise ValueError(f"stage={self.stage}: Table 1 defines stage 1 (32 values) and stage 2 (68)")
        object.__setattr__(self, "preview", check_preview(self.preview))
        object.__setattr__(self, "lap_clock", bool(self.lap_clock))
        check_opponent_encoding(self.opponent_encoding)
        object.__setattr__(self, "opponent_motion", check_opponent_motion(self.stage, self.opponent_motion))
        object.__setattr__(self, "commands", check_layout_commands(self.commands))

    @classmethod
    def of_size(cls, size: int, preview=(), lap_clock: bool = True, opponent_encoding: str = "linear",
                opponent_motion: bool = False, commands: str = "") -> ObservationLayout:  # fmt: skip
        """The layout of ``size`` values with these settings (its stage found from the size, as a checkpoint
        stores it); ValueError when no stage fits."""
        for stage in SIZES:
            if stage == 2 or not opponent_motion:
                layout = cls(stage, preview, lap_clock, opponent_encoding, opponent_motion, commands)
                if layout.size == size:
                    return layout
        motion = (" and the opponents' motion" if opponent_motion else "") + (f" and {commands} commands" if commands else "")
        raise ValueError(f"{size} inputs with a {len(tuple(preview))}-value preview{motion} read no stage of Table 1 "
                         f"({SIZES})")  # fmt: skip

    @property
    def size(self) -> int:
        """Values of the observation."""
        return SIZES[self.stage] + MOTION_COLUMNS * self.opponent_motion + len(self.preview) + self.command_size

    @property
    def command_size(self) -> int:
        """Values of the high-level command at the end of the observation (0 without commands)."""
        return len(self.command_names)

    @property
    def command_names(self) -> tuple[str, ...]:
        """The high-level commands of the observation's one-hot, in order (none without commands)."""
        return COMMAND_SETS[self.commands] if self.commands else ()

    def to_dict(self) -> dict:
        """The settings as plain values (``preview`` a list), as checkpoints and summaries store them."""
        return {"stage": self.stage, "preview": list(self.preview), "lap_clock": self.lap_clock,
                "opponent_encoding": self.opponent_encoding, "opponent_motion": self.opponent_motion,
                "commands": self.commands}  # fmt: skip

    def widened(self, opponent_encoding: str = "linear") -> ObservationLayout:
        """This stage-1 layout at stage 2 (the opponent sectors under ``opponent_encoding``)."""
        return replace(self, stage=2, opponent_encoding=opponent_encoding)

    def names(self) -> list[str]:
        """One name per value (the table above; the opponents' motion and a preview's values after Table 1's)."""
        names = [f"track[{a:+d}]" for a in DEFAULT_ANGLES]
        names += ["speedX", "speedY", "angle", "trackPos", "rpm", "gear", *(f"wheelSpinVel[{i}]" for i in range(4)),
                  "distFromStart", "curLapTime", "prev_steer"]  # fmt: skip
        if self.stage == 2:
            names += [f"opponents[{i}]" for i in range(36)]
        if self.opponent_motion:
            names += [f"closing[{i}]" for i in range(MOTION_COLUMNS)]
        names += [f"preview[{d:g} m]" for d in self.preview]
        return names + [f"command[{c}]" for c in self.command_names]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of every value (float32 arrays, the order of :meth:`names`), from the SCR fields' ranges
        (``protocol.SENSORS``) through the same divisors and clips as :func:`observation_vector`; infinite where the
        field has no bound. Index 29 is in [0, 1] (a place on the lap), the previous steer in [-1, 1], the opponent
        sectors in [0, 1] under either encoding, their motion in [-1, 1], a preview's scaled curvatures unbounded."""
        low, high = [], []
        for name, divisor, clip in SCALED_FIELDS:
            field = SENSORS[name]
            lo, hi = field.low / divisor, field.high / divisor
            if clip is not None:
                lo, hi = min(max(lo, clip[0]), clip[1]), max(min(hi, clip[1]), clip[0])
            low += [lo] * field.count
            high += [hi] * field.count
        curlap = SENSORS["curLapTime"]
        low += [0.0, curlap.low / LAP_TIME_SCALE, -1.0]
        high += [1.0, curlap.high / LAP_TIME_SCALE, 1.0]
        if self.stage == 2:
            low += [0.0] * SENSORS["opponents"].count
            high += [1.0] * SENSORS["opponents"].count
        if self.opponent_motion:
            low += [-1.0] * MOTION_COLUMNS
            high += [1.0] * MOTION_COLUMNS
        low += [-math.inf] * len(self.preview) + [0.0] * self.command_size
        high += [math.inf] * len(self.preview) + [1.0] * self.command_size
        return np.asarray(low, dtype=np.float32), np.asarray(high, dtype=np.float32)


def observation_vector(scr: TensorDictBase, prev_steer: torch.Tensor, track_length, stage: int = 1,
                       lap_clock: bool = True, opponent_encoding: str = "linear") -> torch.Tensor:  # fmt: skip
    """Table 1's vector, shape ``batch + (32,)`` (stage 1) or ``batch + (68,)`` (stage 2), float32.

    ``scr`` holds the raw fields (each ``batch + (n,)``); ``prev_steer`` is ``batch + (1,)``;
    ``track_length`` (m) a float or a ``batch + (1,)`` tensor; ``lap_clock=False`` zeroes indices 29 and 30;
    ``opponent_encoding`` is how stage 2 carries the sectors (:func:`encode_opponents`).
    """
    parts = []
    for name, divisor, clip in SCALED_FIELDS:
        value = scr.get(name) / divisor
        parts.append(value.clamp(*clip) if clip is not None else value)
    parts += [*_lap_clock(scr, track_length, lap_clock), prev_steer.to(torch.float32)]
    if stage == 2:
        parts.append(encode_opponents(scr.get("opponents"), opponent_encoding))
    return torch.cat(parts, dim=-1).to(torch.float32)


def _lap_clock(scr: TensorDictBase, track_length, on: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices 29 and 30: distFromStart / track_length and curLapTime / 120, or zeros."""
    s, t = scr.get("distFromStart"), scr.get("curLapTime")
    if not on:
        return torch.zeros_like(s), torch.zeros_like(t)
    return s / track_length, t / LAP_TIME_SCALE


class ObservationVector(Transform):
    """Writes ``"observation"`` (Table 1, stage 1 or 2) on every reset and step.

    Reads ``("scr", ...)``, ``"sent"`` (its steer is index 31) and
    ``"track_length"`` (m, the scale of index 29) of the same env output.

    Args:
        stage: 1 (32 values) or 2 (68, with opponents).
        lap_clock: False writes 0 at indices 29 and 30 (where and when on the lap).
        opponent_encoding: ``"linear"`` (Table 1) or ``"log"``, how stage 2 carries the sectors.
    """

    def __init__(self, stage: int = 1, lap_clock: bool = True, opponent_encoding: str = "linear") -> None:
        layout = ObservationLayout(stage, lap_clock=lap_clock, opponent_encoding=opponent_encoding)  # checks them
        super().__init__(in_keys=[SCR, SENT, TRACK_LENGTH], out_keys=[OBSERVATION])
        self.stage, self.lap_clock, self.opponent_encoding = layout.stage, layout.lap_clock, layout.opponent_encoding

    def _write(self, out: TensorDictBase) -> TensorDictBase:
        steer = out.get(SENT)[..., _SENT_STEER]
        return out.set(OBSERVATION, observation_vector(out.get(SCR), steer, out.get(TRACK_LENGTH), self.stage,
                                                       self.lap_clock, self.opponent_encoding))  # fmt: skip

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        observation_spec[OBSERVATION] = Unbounded(shape=batch + (SIZES[self.stage],), dtype=torch.float32)
        return observation_spec
