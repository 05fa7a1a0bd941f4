"""The analytic teacher: a deterministic controller from raw SCR fields to the policy's action.

A compact v5/v6 controller of seed 004 (section 4.4.1):

- speed target, decoupled: v_apex = apex_coeff * sqrt(sev) from the tightest
  forward reading ``sev``; v* = sqrt(v_apex^2 + reach_coeff * (fwd - reach_margin))
  from the most open reading ``fwd`` (the braking reach), times the segment
  speed of the current 24th of the lap, clamped to [min_speed, top_speed];
- predictive braking: brake in proportion to the overspeed beyond brake_margin;
  throttle in proportion to the underspeed, cut while steering hard;
- out-in-out line: target trackPos rho* = -line_entry * turn * sharp while the
  corner is ahead, +line_apex * turn * sharp once sev < apex_switch (turn > 0
  for a left corner, sharp in [0, 1] from sev);
- steering: heading and lateral error to rho*, plus a pull toward the most
  open forward beam (anticipates the corner), gains damped with speed.

It writes ``"action"`` = (steer, accel-brake) in [-1, 1]^2 and drives through
the same :class:`racer.transforms.DrivingAids` as every other policy (gears,
traction control and launch assist live there). Works for any batch shape.
It computes in NumPy (float32): on one car's few values a NumPy op costs a
fraction of a torch op, and the search runs it on every tick of every trial.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch
from tensordict import TensorDictBase

from racer.protocol import DEFAULT_ANGLES
from racer.keys import SCR, TRACK_LENGTH
from racer.teacher.params import TeacherParams
from racer.transforms.aids import ACTION, AidsConfig, clip, numpy_fields

_AHEAD = 9  # index of the 0-degree beam in the standard angle set
_LEFT = slice(5, 9)  # -20 .. -5 degrees
_RIGHT = slice(10, 14)  # 5 .. 20 degrees
_FAN = slice(4, 15)  # -30 .. 30 degrees
_FAN_ANGLES = (np.array(DEFAULT_ANGLES[4:15]) * (math.pi / 180.0)).astype(np.float32)  # rad, negative = left
FIELDS = ("track", "speedX", "angle", "trackPos", "distFromStart")  # the raw fields the teacher reads


def teacher_action(scr: Mapping[str, np.ndarray], p: TeacherParams, segments: np.ndarray, track_length) -> np.ndarray:
    """(steer, accel-brake), float32 ``batch + (2,)``, from the raw fields (float32 NumPy arrays shaped
    ``batch + (n,)``); ``segments`` are the 24 segment speed factors (float32); ``track_length`` (m, a float
    or a ``batch + (1,)`` array) places distFromStart in its segment."""
    track = np.maximum(scr["track"], 0.0)
    speed, angle, pos = scr["speedX"], scr["angle"], scr["trackPos"]
    h = int(round(p.sev_halfwidth))
    sev = track[..., _AHEAD - h : _AHEAD + h + 1].min(-1, keepdims=True)
    fwd = track[..., 7:12].max(-1, keepdims=True)

    v_apex = p.apex_coeff * _sqrt(sev)
    target = _sqrt(v_apex**2 + p.reach_coeff * np.maximum(fwd - p.reach_margin, 0.0))
    segment = (scr["distFromStart"] / track_length * len(segments)).astype(np.int64) % len(segments)
    target = np.minimum(np.maximum(target * segments[segment], p.min_speed), p.top_speed)

    turn = clip((track[..., _LEFT].mean(-1, keepdims=True) - track[..., _RIGHT].mean(-1, keepdims=True)) / 20.0, -1, 1)
    sharp = clip(1.0 - sev / p.sharp_scale, 0.0, 1.0)
    line = np.where(sev < p.apex_switch, p.line_apex * turn * sharp, -p.line_entry * turn * sharp)

    open_beam = _FAN_ANGLES[track[..., _FAN].argmax(-1)[..., None]]
    damp = 1.0 + p.steer_speed_damp * np.maximum(speed, 0.0)
    steer = p.steer_angle_gain * angle - p.steer_pos_gain * (pos - line) - p.steer_open_gain * open_beam
    steer = clip(steer / damp, -1.0, 1.0)

    under = target - speed
    throttle = clip(p.throttle_gain * under, 0.0, 1.0) * (1.0 - p.corner_throttle_cut * np.abs(steer))
    brake = clip(p.brake_gain * (-under - p.brake_margin), 0.0, 1.0)
    ab = np.where(under > 0, throttle, -brake)
    return np.concatenate([steer, ab], axis=-1).astype(np.float32)


def _sqrt(x: np.ndarray) -> np.ndarray:
    # torch's float32 sqrt (vectorised, not always rounded as np.sqrt): the teacher's recorded laps,
    # the tuned parameters and the students distilled from it were all made with it
    return torch.from_numpy(np.ascontiguousarray(x)).sqrt().numpy()


class Teacher:
    """The analytic controller as a policy: ``td -> td`` with ``"action"`` set (see :func:`teacher_action`).

    Reads ``("scr", NAME)`` for :data:`FIELDS` and ``"track_length"`` (m, the env's).

    Args:
        params: a point of the parameter space (defaults: hand-set values).
    """

    def __init__(self, params: TeacherParams | None = None) -> None:
        self.params = params or TeacherParams()
        self.segments = np.asarray(self.params.segments, dtype=np.float32)

    @property
    def aids(self) -> AidsConfig:
        """The aids it drives through: the parameters' own aids knobs."""
        return self.params.aids()

    #: The layout of its observation: None, the teacher reads raw fields only.
    observation = None

    def act(self, scr: Mapping[str, np.ndarray], track_length) -> np.ndarray:
        """The action for raw fields given as NumPy arrays (the fast path of one car)."""
        return teacher_action(scr, self.params, self.segments, track_length)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        length = td.get(TRACK_LENGTH, None)
        if length is None:
            raise KeyError(f"the teacher reads {TRACK_LENGTH!r} (m, TorcsEnv writes it) beside ('scr', NAME); it is missing")
        action = self.act(numpy_fields(td.get(SCR), FIELDS), length.numpy())
        td.set(ACTION, torch.from_numpy(action))
        return td
