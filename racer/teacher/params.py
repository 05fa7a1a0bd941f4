"""The analytic teacher's named parameters, their defaults and bounds, in one place.

This is the search space of the Optuna issue: each entry is
``name: (default, low, high)``; :class:`TeacherParams` carries one point of it.
Speeds are km/h, distances m, angles rad, steering in command units.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

#: name -> (default, low, high)
SPACE: dict[str, tuple[float, float, float]] = {
    # speed model (v5): apex speed from the tightest forward reading, plus a braking-reach term
    "apex_coeff": (12.0, 4.0, 40.0),         # v_apex = apex_coeff * sqrt(sev)
    "reach_coeff": (240.0, 50.0, 800.0),     # v*^2 = v_apex^2 + reach_coeff * (fwd - reach_margin)
    "reach_margin": (12.0, 0.0, 60.0),       # m of the open reading not usable for braking
    "top_speed": (330.0, 150.0, 340.0),      # clamp of the target speed
    "min_speed": (55.0, 30.0, 100.0),        # floor of the target speed
    "sev_halfwidth": (2.0, 1.0, 4.0),        # beams either side of straight ahead for "sev"
    # predictive braking and throttle
    "brake_gain": (0.08, 0.01, 0.5),         # brake per km/h over target
    "brake_margin": (2.0, 0.0, 15.0),        # km/h over target before braking
    "throttle_gain": (0.15, 0.02, 1.0),      # throttle per km/h under target
    "corner_throttle_cut": (0.55, 0.0, 1.0), # throttle removed per unit |steer|
    # steering control
    "steer_angle_gain": (1.3, 0.3, 4.0),     # steer per rad of heading error
    "steer_pos_gain": (0.45, 0.05, 2.0),     # steer per unit of lateral error (trackPos)
    "steer_speed_damp": (0.004, 0.0, 0.02),  # gain reduction per km/h: gains / (1 + damp * v)
    "steer_open_gain": (0.6, 0.0, 3.0),      # steer per rad toward the most open forward beam
    # out-in-out racing line (v6): 0 recovers the v5 centre line
    "line_entry": (0.35, 0.0, 0.9),          # outside on entry: rho* = -line_entry * turn * sharp
    "line_apex": (0.25, 0.0, 0.9),           # inside at the apex:  rho* = +line_apex * turn * sharp
    "sharp_scale": (70.0, 10.0, 200.0),      # m: sharp = clip(1 - sev / sharp_scale, 0, 1)
    "apex_switch": (45.0, 5.0, 150.0),       # m of sev below which the line moves inside
}


@dataclass(frozen=True)
class TeacherParams:
    """One point of :data:`SPACE`; unspecified names take their defaults."""

    apex_coeff: float = SPACE["apex_coeff"][0]
    reach_coeff: float = SPACE["reach_coeff"][0]
    reach_margin: float = SPACE["reach_margin"][0]
    top_speed: float = SPACE["top_speed"][0]
    min_speed: float = SPACE["min_speed"][0]
    sev_halfwidth: float = SPACE["sev_halfwidth"][0]
    brake_gain: float = SPACE["brake_gain"][0]
    brake_margin: float = SPACE["brake_margin"][0]
    throttle_gain: float = SPACE["throttle_gain"][0]
    corner_throttle_cut: float = SPACE["corner_throttle_cut"][0]
    steer_angle_gain: float = SPACE["steer_angle_gain"][0]
    steer_pos_gain: float = SPACE["steer_pos_gain"][0]
    steer_speed_damp: float = SPACE["steer_speed_damp"][0]
    steer_open_gain: float = SPACE["steer_open_gain"][0]
    line_entry: float = SPACE["line_entry"][0]
    line_apex: float = SPACE["line_apex"][0]
    sharp_scale: float = SPACE["sharp_scale"][0]
    apex_switch: float = SPACE["apex_switch"][0]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            _, low, high = SPACE[f.name]
            if not low <= value <= high:
                raise ValueError(f"teacher parameter {f.name}={value} is outside its bounds [{low}, {high}]")

    @classmethod
    def load(cls, path: str | Path) -> TeacherParams:
        """Read a JSON object of name -> value (as the Optuna export writes); unknown names are an error."""
        data = json.loads(Path(path).read_text())
        unknown = sorted(set(data) - set(SPACE))
        if unknown:
            raise ValueError(f"{path}: unknown teacher parameters {unknown}; known: {sorted(SPACE)}")
        return cls(**data)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)
