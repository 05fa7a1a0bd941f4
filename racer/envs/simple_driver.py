"""A deliberately simple scripted driver: a TorchRL policy from raw SCR fields to the command.

It exists to show the environment works end to end (tests, demos,
benchmarks), not to be fast: it follows the track axis with a proportional
steer, picks a target speed from the free distance ahead and shifts on engine
speed. Reads ``("scr", "angle" | "trackPos" | "track" | "speedX" | "rpm" |
"gear")`` and writes ``("command", "accel" | "brake" | "steer" | "clutch" |
"gear")``, for any batch shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from racer.keys import COMMAND, SCR


@dataclass
class SimpleDriver:
    """Proportional steering, distance-based speed target, rpm gearbox.

    Attributes:
        steer_gain: steer per rad of heading error; the lateral term is half of it per unit trackPos.
        min_speed, max_speed: bounds of the target speed, km/h.
        speed_per_metre: target speed gained per metre of free track ahead, km/h/m.
        upshift_rpm, downshift_rpm: engine speed in the SCR ``rpm`` field's unit (``protocol.SCR_RPM_PER_RPM``).
        steer_throttle_cut: throttle removed per unit of |steer|.
    """

    steer_gain: float = 1.0 / 0.366
    min_speed: float = 45.0
    max_speed: float = 160.0
    speed_per_metre: float = 0.9
    upshift_rpm: float = 17000.0
    downshift_rpm: float = 9000.0
    steer_throttle_cut: float = 0.8

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        scr = td.get(SCR)
        angle, pos = scr.get("angle"), scr.get("trackPos")
        track, speed = scr.get("track"), scr.get("speedX")
        rpm, gear = scr.get("rpm"), scr.get("gear")
        steer = ((angle - 0.5 * pos) * self.steer_gain).clamp(-1.0, 1.0)
        ahead = track[..., 8:11].amax(dim=-1, keepdim=True).clamp(min=0.0)
        target = (self.min_speed + self.speed_per_metre * ahead).clamp(max=self.max_speed)
        # less throttle while steering hard, so the rear does not step out on corner exits
        accel = torch.minimum(((target - speed) / 10.0).clamp(0.0, 1.0), 1.0 - self.steer_throttle_cut * steer.abs())
        brake = ((speed - target) / 20.0).clamp(0.0, 1.0)
        gear = gear.round().long().clamp(min=1)
        gear = torch.where(rpm > self.upshift_rpm, gear + 1, gear)
        gear = torch.where((rpm < self.downshift_rpm) & (gear > 1), gear - 1, gear).clamp(1, 6)
        td.set((COMMAND, "steer"), steer)
        td.set((COMMAND, "accel"), accel)
        td.set((COMMAND, "brake"), brake)
        td.set((COMMAND, "clutch"), torch.zeros_like(accel))
        td.set((COMMAND, "gear"), gear)
        return td
