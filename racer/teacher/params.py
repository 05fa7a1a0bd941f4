"""The analytic teacher's named parameters, their defaults and bounds, in one place.

:data:`SPACE` is the search space of :mod:`racer.tune`, ``name: (default, low,
high)``, 50 names in three groups:

- controller: the speed model, braking, throttle, steering and racing line;
- segment speeds ``seg_00`` .. ``seg_23``: multipliers of the target speed in
  each 24th of the lap (by distFromStart), 1 = the model's own target;
- aids: shift points (true rpm), traction control, ABS and launch assist. These
  travel with the teacher's parameters into the one :class:`AidsConfig` that
  collection, training, evaluation and scoring share (:meth:`TeacherParams.aids`):
  a tuned shift schedule must reach the student's data and its deployment alike.

Speeds are km/h, distances m, angles rad, steering in command units.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from racer.atomic import write_json
from racer.transforms.aids import AidsConfig

SEGMENTS = 24

CONTROLLER: dict[str, tuple[float, float, float]] = {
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
}  # fmt: skip
SEGMENT_SPACE = {f"seg_{i:02d}": (1.0, 0.75, 1.3) for i in range(SEGMENTS)}
AIDS: dict[str, tuple[float, float, float]] = {
    "upshift_rpm": (17800.0, 15000.0, 18700.0),
    "downshift_rpm": (9000.0, 6000.0, 12000.0),
    "tcs_sigma0": (5.0, 1.0, 20.0),
    "tcs_floor": (0.1, 0.02, 0.5),
    "abs_slip": (0.2, 0.05, 0.5),
    "abs_release": (0.5, 0.1, 0.9),
    "launch_gain": (0.30, 0.0, 1.0),
    "launch_speed": (40.0, 10.0, 80.0),
}
#: every name -> (default, low, high)
SPACE: dict[str, tuple[float, float, float]] = {**CONTROLLER, **SEGMENT_SPACE, **AIDS}


def _defaults(group: dict) -> dict[str, float]:
    return {name: spec[0] for name, spec in group.items()}


@dataclass(frozen=True)
class TeacherParams:
    """One point of :data:`SPACE`: the controller's knobs, the 24 segment speeds and the aids' knobs."""

    controller: dict[str, float] = field(default_factory=lambda: _defaults(CONTROLLER))
    segments: tuple[float, ...] = (1.0,) * SEGMENTS
    aids_knobs: dict[str, float] = field(default_factory=lambda: _defaults(AIDS))

    def __post_init__(self) -> None:
        flat = self.to_flat()
        if set(flat) != set(SPACE):
            raise ValueError(f"teacher parameters must name exactly {len(SPACE)} knobs; got {sorted(flat)}")
        for name, value in flat.items():
            _, low, high = SPACE[name]
            if not low <= value <= high:
                raise ValueError(f"teacher parameter {name}={value} is outside its bounds [{low}, {high}]")

    def __getattr__(self, name: str) -> float:
        # controller knobs read as attributes: params.apex_coeff
        try:
            return self.__dict__["controller"][name]
        except KeyError:
            raise AttributeError(name) from None

    @classmethod
    def from_flat(cls, values: dict[str, float]) -> TeacherParams:
        """From ``name -> value`` (as Optuna proposes them); missing names take their defaults."""
        unknown = sorted(set(values) - set(SPACE))
        if unknown:
            raise ValueError(f"unknown teacher parameters {unknown}; known: {sorted(SPACE)}")
        merged = {**_defaults(SPACE), **values}
        return cls(
            controller={k: float(merged[k]) for k in CONTROLLER},
            segments=tuple(float(merged[k]) for k in SEGMENT_SPACE),
            aids_knobs={k: float(merged[k]) for k in AIDS},
        )

    def to_flat(self) -> dict[str, float]:
        return {**self.controller, **dict(zip(SEGMENT_SPACE, self.segments)), **self.aids_knobs}

    def aids(self, base: AidsConfig | None = None) -> AidsConfig:
        """``base`` (default: the defaults) with this point's shift, traction, ABS and launch settings."""
        return (base or AidsConfig()).with_overrides(**self.aids_knobs)

    @classmethod
    def load(cls, path: str | Path) -> TeacherParams:
        """Read a JSON object of name -> value (the Optuna export); unknown names are an error."""
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"no teacher parameter file at {path}") from None
        try:
            return cls.from_flat(data)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None

    def save(self, path: str | Path) -> None:
        """Write the flat name -> value JSON that :meth:`load` reads (atomically)."""
        write_json(Path(path), self.to_flat())
