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
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from racer.envs.torcs.protocol import DEFAULT_ANGLES

from racer.keys import SCR
from racer.teacher.params import TeacherParams
from racer.transforms.aids import ACTION

_AHEAD = 9  # index of the 0-degree beam in the standard angle set
_LEFT = slice(5, 9)  # -20 .. -5 degrees
_RIGHT = slice(10, 14)  # 5 .. 20 degrees
_FAN = slice(4, 15)  # -30 .. 30 degrees
_FAN_ANGLES = torch.tensor(DEFAULT_ANGLES[4:15], dtype=torch.float64) * (math.pi / 180.0)  # rad, negative = left


class Teacher:
    """The analytic controller as a policy: ``td -> td`` with ``"action"`` set.

    Args:
        params: a point of the parameter space (defaults: hand-set values).
        track_length: m of a lap, to place distFromStart in a segment (corkscrew: 3,608).
    """

    def __init__(self, params: TeacherParams | None = None, track_length: float = 3608.0) -> None:
        self.params = params or TeacherParams()
        self.track_length = track_length
        self._segments = torch.tensor(self.params.segments)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        p = self.params
        scr = td.get(SCR)
        track = scr.get("track").clamp(min=0.0)
        speed, angle, pos = scr.get("speedX"), scr.get("angle"), scr.get("trackPos")
        h = int(round(p.sev_halfwidth))
        sev = track[..., _AHEAD - h : _AHEAD + h + 1].amin(-1, keepdim=True)
        fwd = track[..., 7:12].amax(-1, keepdim=True)

        v_apex = p.apex_coeff * sev.sqrt()
        target = (v_apex**2 + p.reach_coeff * (fwd - p.reach_margin).clamp(min=0.0)).sqrt()
        segment = (scr.get("distFromStart") / self.track_length * len(self._segments)).long() % len(self._segments)
        target = (target * self._segments.to(target.dtype)[segment]).clamp(p.min_speed, p.top_speed)

        turn = ((track[..., _LEFT].mean(-1, keepdim=True) - track[..., _RIGHT].mean(-1, keepdim=True)) / 20.0).clamp(-1, 1)
        sharp = (1.0 - sev / p.sharp_scale).clamp(0.0, 1.0)
        line = torch.where(sev < p.apex_switch, p.line_apex * turn * sharp, -p.line_entry * turn * sharp)

        open_beam = _FAN_ANGLES.to(track.dtype)[track[..., _FAN].argmax(-1, keepdim=True)]
        damp = 1.0 + p.steer_speed_damp * speed.clamp(min=0.0)
        steer = p.steer_angle_gain * angle - p.steer_pos_gain * (pos - line) - p.steer_open_gain * open_beam
        steer = (steer / damp).clamp(-1.0, 1.0)

        under = target - speed
        throttle = (p.throttle_gain * under).clamp(0.0, 1.0) * (1.0 - p.corner_throttle_cut * steer.abs())
        brake = (p.brake_gain * (-under - p.brake_margin)).clamp(0.0, 1.0)
        ab = torch.where(under > 0, throttle, -brake)
        td.set(ACTION, torch.cat([steer, ab], dim=-1))
        return td
