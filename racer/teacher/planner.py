"""The planning teacher: a racing line and a speed profile planned on a track model, followed by a tracking
controller through the same driving aids as every policy.

    model = TrackModel.load(path)                 # or fit_track_model(drive_warmup(lane), name)
    planner = Planner(model, car, PlannerParams())  # car: racer.track.car.CarModel, from the same warm-up
    action = planner.act(scr)                     # (steer, accel-brake) from raw SCR fields

Plan (:mod:`racer.track.plan`): the minimum-curvature line within the width
less ``margin`` (scaled by ``aggressiveness``), its curvature, and the speed
profile of :class:`racer.track.plan.CarLimits`: the car model's grip,
downforce, acceleration and top speed (:mod:`racer.track.car`, measured on the
warm-up lap), each times a scale of the parameters;
practice laps (:mod:`racer.teacher.practice`) may lower its cornering limit
where the car ran wide (:meth:`Planner.slow_down`).

Tracking, at the car's ``distFromStart`` s and speed v (m/s):

- steering (Stanley): ``delta = angle + atan(dline/ds) + clip(atan(k_lat * (line - d) / v),
  +-max_correction) + atan(wheelbase * kappa(s + v * lookahead))``, rad, over the lock
  ``steer_scale * steer_gain * wheelbase`` (the car model's gain: the command that turns the car on the
  curvature kappa at low speed is ``kappa / steer_gain``; ``steer_scale`` under 1 steers harder); d
  is the car's offset from the axis (``trackPos * width / 2``), ``line`` the planned one (the
  clip keeps a large error, as on the grid, from turning the car across the track); |delta| is
  bounded by ``atan(wheelbase * a_max / v^2) + max_slip``, the tightest turn the grip allows
  (a_max = grip (g + downforce v^2), the limits') plus a slip angle, since wheels turned beyond that scrub
  speed without turning the car more;
- speed: the profile at ``s + v * lookahead``; throttle in proportion to the
  shortfall, less ``corner_throttle_cut * |steer|`` (grip that steering uses),
  brake in proportion to the excess beyond ``brake_margin``;
- traffic (:mod:`racer.teacher.traffic`): with a car in its path ahead, the line
  to follow moves beside it on the side with room and the speed is capped to
  follow it; with none in range the plan alone drives;
- a high-level command (``"high_level_command"``, :mod:`racer.transforms.command`):
  keep_left and keep_right drive a line of their own, the minimum-curvature line
  within the command's band (narrowed by :data:`BAND_MARGIN`) with
  its own speed profile (:meth:`Planner.line`); follow_line, or no command,
  the racing line. When the command changes, the line moves from the old one
  to the new one linearly over :data:`TRANSITION` m raced, at the lower of
  the two lines' speeds. The traffic commands drive the racing line:
  pass_left and pass_right pass a car in the way on that side only (it is
  followed where that side has no room; its line is approached at most
  :data:`COMMANDED_SHIFT` m at a time), hold passes none and follows
  every car ahead near its path.

Parameters are few (:data:`PLANNER_SPACE`: default, low, high), in the flat
JSON format of the teacher's parameter files: the car's limits as shares of
what its model measured (dimensionless, the same for every car), the line's
margins and the controller's gains; ``tcs_sigma0`` is the driving aids'
traction-control threshold (Eq. 2), and ``upshift`` the fraction of the rev
limit where the car model's gearbox (:meth:`racer.track.car.CarModel.aids`)
shifts up: the aids the planner sets.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase

from racer.atomic import write_json
from racer.keys import SCR
from racer.transforms.command import (BANDS, COMMANDS, HIGH_LEVEL_COMMAND, PASS_SIDES, TRAFFIC_COMMANDS,
                                      check_command_set)  # fmt: skip
from racer.track.car import CarModel
from racer.track.model import TrackModel
from racer.protocol import OPPONENT_RANGE
from racer.teacher.traffic import Traffic, TrafficRules
from racer.track.plan import G, CarLimits, line_curvature, racing_line, speed_profile
from racer.transforms.aids import ACTION, AidsConfig, numpy_fields

__all__ = ["FIELDS", "PLANNER_SPACE", "Planner", "PlannerParams", "SHIPPED"]

#: The shipped parameters: ``racer.tune controller=planner`` over the six development tracks (docs/teachers.md).
SHIPPED = Path(__file__).resolve().parents[2] / "conf" / "planner" / "tuned.json"

#: every knob -> (default, low, high)
PLANNER_SPACE: dict[str, tuple[float, float, float]] = {
    "grip_scale": (0.7, 0.6, 1.6),        # of the car model's grip (its braking at low speed over g)
    "downforce_scale": (1.0, 0.0, 3.0),  # of the car model's downforce (how its braking grows with speed)
    "accel_scale": (0.8, 0.3, 3.0),      # of the car model's full-throttle acceleration at low speed
    "top_speed_scale": (0.92, 0.6, 1.1),  # of the car model's top speed (top gear at the rev limit)
    "brake": (0.9, 0.3, 1.2),            # share of the grip used for braking
    "margin": (1.5, 0.5, 5.0),           # m kept from each edge by the line
    "aggressiveness": (1.0, 0.0, 1.0),   # 0: centre line, 1: minimum curvature
    "lookahead": (0.15, 0.0, 1.0),       # s of travel ahead for the speed and the curvature
    "k_lat": (1.5, 0.1, 10.0),           # Stanley gain on the lateral error, 1/s
    "wheelbase": (2.6, 1.5, 4.0),        # m, for the curvature feed-forward
    "steer_scale": (0.86, 0.4, 1.9),     # the steering's lock over the car model's: full command turns
                                         # atan(steer_scale * steer_gain * wheelbase) rad
    "throttle_gain": (0.5, 0.05, 3.0),   # throttle per m/s under the target
    "brake_gain": (0.3, 0.02, 3.0),      # brake per m/s over the target plus the margin
    "brake_margin": (0.5, 0.0, 5.0),     # m/s over the target before braking
    "max_correction": (0.3, 0.05, 1.5),  # rad, the most the lateral-error term may turn the wheels
    "corner_throttle_cut": (0.0, 0.0, 1.0),  # throttle removed per unit of |steer| (the tyres' grip is shared)
    "tcs_sigma0": (5.0, 1.0, 40.0),      # rad/s of rear-over-front wheel spin the traction control allows
    "max_slip": (1.5, 0.01, 1.5),        # rad the steering may exceed the grip's tightest turn by (1.5: no bound)
    "upshift": (0.944, 0.85, 0.99),      # of the car model's rev limit: where the gearbox shifts up
}
FIELDS = ("speedX", "angle", "trackPos", "distFromStart", "distRaced", "opponents")  # the raw fields the planner reads
PASS_CURVATURE = 1.0 / 250.0  # 1/m: the line's curvature below which it may leave the line to pass ...
PASS_TIME = 2.0  # s: ... over this much travel ahead (at least PASS_PREVIEW m)
PASS_PREVIEW = 50.0  # m
#: Of trackPos: a commanded line keeps this far inside its band's edge towards the axis, and the second this far
#: inside its edge towards the track's edge (a car running wide there leaves the track).
BAND_MARGIN = (0.05, 0.15)
TRANSITION = 100.0  # m raced over which a new command's line takes over from the last one's
#: m: the most the line of a pass on a commanded side (pass_left, pass_right) is taken to be from the car; its
#: lateral error is clipped to this, so the car moves across at about ``k_lat`` times this, in m/s.
COMMANDED_SHIFT = 1.0
#: A commanded line's speed profile assumes these shares of the racing line's grip (and downforce) and of its
#: acceleration: a line held inside a band runs nearer an edge, where practice has not slowed the plan.
BAND_GRIP, BAND_ACCEL = 0.85, 0.6


def _slope(offset: np.ndarray, step: float) -> np.ndarray:
    """d offset / ds of a closed line sampled every ``step`` m (central differences)."""
    return (np.roll(offset, -1) - np.roll(offset, 1)) / (2 * step)


@dataclass(frozen=True)
class Line:
    """A planned line: its offset from the axis (m, positive left), curvature (1/m), the steps to the next
    sample (m), the speed profile (m/s), the offset's slope (d offset / ds) and the scale practice set on its
    cornering limit, each one value per model sample."""

    offset: np.ndarray
    curvature: np.ndarray
    steps: np.ndarray
    speed: np.ndarray
    slope: np.ndarray
    scale: np.ndarray


@dataclass(frozen=True)
class PlannerParams:
    """One point of :data:`PLANNER_SPACE`: ``values`` holds every knob (names left out take their defaults);
    the driving aids take ``tcs_sigma0`` and keep their other defaults."""

    values: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.values) - set(PLANNER_SPACE))
        if unknown:
            absolute = sorted(set(unknown) & {"grip", "downforce", "accel", "top_speed"})
            hint = (f"; {absolute} are now shares of the car model's measured limits ({[n + '_scale' for n in absolute]}"
                    ": divide each by the car model's value, in ~/.cache/racer/tracks/*.car.json)") if absolute else ""
            raise ValueError(f"unknown planner parameters {unknown}; known: {sorted(PLANNER_SPACE)}{hint}")
        for name, value in self.values.items():
            _, low, high = PLANNER_SPACE[name]
            if not low <= value <= high:
                raise ValueError(f"planner parameter {name}={value} is outside its bounds [{low}, {high}]")
        object.__setattr__(self, "values", {**{k: v[0] for k, v in PLANNER_SPACE.items()}, **self.values})

    def __getattr__(self, name: str) -> float:
        # knobs read as attributes: params.grip (the controller reads several a tick)
        try:
            return self.__dict__["values"][name]
        except KeyError:
            raise AttributeError(name) from None

    def aids(self) -> AidsConfig:
        return AidsConfig(tcs_sigma0=self.tcs_sigma0)

    def limits(self, car: CarModel) -> CarLimits:
        """The speed profile's limits: the car model's, each times its scale."""
        return CarLimits(
            grip=self.grip_scale * car.grip, downforce=self.downforce_scale * car.downforce,
            accel=self.accel_scale * car.accel, top_speed=self.top_speed_scale * car.top_speed / 3.6, brake=self.brake,
        )  # fmt: skip

    @classmethod
    def named(cls, name: str | None) -> "PlannerParams":
        """``None``: the shipped tuned parameters (:data:`SHIPPED`); ``"defaults"``: the space's defaults; else
        a parameter file."""
        if name == "defaults":
            return cls()
        return cls.load(SHIPPED if name is None else name)

    @classmethod
    def load(cls, path: str | Path) -> "PlannerParams":
        """Read a flat JSON object of name -> value; unknown names or values out of bounds are an error."""
        try:
            data = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"no planner parameter file at {path}") from None
        try:
            return cls({k: float(v) for k, v in data.items()})
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None

    def save(self, path: str | Path) -> None:
        write_json(Path(path), dict(self.values))


class Planner:
    """The planning teacher on one track model; a policy ``td -> td`` writing ``"action"``, or :meth:`act` on
    NumPy fields. Reads ``("scr", NAME)`` for :data:`FIELDS`. Called every tick of an episode in order (its
    :attr:`traffic` estimates the closing speed of the car ahead from one tick to the next). A
    ``"high_level_command"`` one-hot is read as a command of ``command_set``
    (:data:`racer.transforms.command.COMMAND_SETS`).

    Attributes:
        offset: m, the planned line's offset from the axis at each model sample (positive left).
        speed: m/s, the planned speed at each sample.
        curvature: 1/m, the planned line's curvature at each sample.
        steps: m, the line's length from each sample to the next.
        scale: the factor on each sample's cornering limit (v^2) that practice laps set (:meth:`slow_down`; 1
            where none did).
    """

    observation = None  # reads raw fields only

    def __init__(self, model: TrackModel, car: CarModel, params: PlannerParams | None = None,
                 traffic: TrafficRules | None = None, command_set: str = "road") -> None:  # fmt: skip
        self.model, self.car, self.params = model, car, params or PlannerParams()
        self.command_names = check_command_set(command_set)
        p = self.params
        self.limits = p.limits(car)
        self.band_limits = replace(self.limits, grip=BAND_GRIP * self.limits.grip,
                                   downforce=BAND_GRIP * self.limits.downforce, accel=BAND_ACCEL * self.limits.accel)
        self.offset = racing_line(model, margin=p.margin, aggressiveness=p.aggressiveness)
        self.curvature, self.steps = line_curvature(model, self.offset)
        self.scale = np.ones(len(self.offset))
        self.speed = speed_profile(self.curvature, self.steps, self.limits)
        self.slope = _slope(self.offset, model.step)
        self._lock = p.steer_scale * car.steer_gain * p.wheelbase  # rad of delta at full command
        self.traffic = Traffic(traffic)
        self._lines: dict[str, Line] = {}  # the commanded lines planned so far (line())
        self._command, self._previous, self._switched = "follow_line", None, 0.0  # m raced at the last change
        self._raced = math.inf  # m, distRaced a tick before: lower now is a new episode
        #: the warm-up that built ``model`` for this run (ticks, wall times, file), or None when it was cached
        self.warmup: dict | None = None
        #: what practice laps did to the plan (:meth:`racer.teacher.practice.Practice.summary`), or None
        self.practice: dict | None = None

    @property
    def aids(self) -> AidsConfig:
        """The parameters' aids with the car model's gearbox, shifting up at ``upshift`` of its rev limit."""
        return self.car.aids(self.params.aids(), upshift=self.params.upshift)

    def slow_down(self, spots, factor: float = 0.9, before: float = 60.0, after: float = 20.0,
                  command: str = "follow_line") -> None:  # fmt: skip
        """Lower the cornering limit (v^2 times ``factor``) of ``command``'s line (:meth:`line`) from ``before`` m
        ahead of each of ``spots`` (m along the lap, where the car ran wide) to ``after`` m past it, and plan its
        speeds again."""
        m = self.model
        scale = self.line(command).scale.copy()
        for spot in spots:
            reach = ((m.s - spot + before) % m.length) <= before + after
            scale[reach] *= factor
        self.set_scale(scale, command)

    def set_scale(self, scale: np.ndarray, command: str = "follow_line") -> None:
        """Plan the speeds of ``command``'s line with ``scale`` on each sample's cornering limit (v^2; 1: the
        grip's own)."""
        scale = np.asarray(scale, dtype=np.float64).copy()
        if command == "follow_line":
            self.scale = scale
            self.speed = speed_profile(self.curvature, self.steps, self.limits, self.scale)
            return
        ln = self.line(command)
        speed = speed_profile(ln.curvature, ln.steps, self.band_limits, scale)
        self._lines[command] = Line(ln.offset, ln.curvature, ln.steps, speed, ln.slope, scale)

    def line(self, command: str = "follow_line") -> Line:
        """The line a high-level command drives (:data:`racer.transforms.command.COMMANDS`): the racing line for
        follow_line; for a band, the minimum-curvature line within it less :data:`BAND_MARGIN` (and
        the parameters' margin from the edges), with its speed profile under :attr:`band_limits` and a scale of
        its own (1 until practice of that command slows it: :func:`racer.teacher.practice.practise`); planned
        on first use."""
        if command == "follow_line":
            return Line(self.offset, self.curvature, self.steps, self.speed, self.slope, self.scale)
        if command not in BANDS:
            raise ValueError(f"high-level command {command!r}: the planner plans a line for each of {COMMANDS}")
        if command not in self._lines:
            low, high = BANDS[command]
            inner, outer = BAND_MARGIN
            band = (low + inner, high - outer) if low >= 0 else (low + outer, high - inner)
            p, m = self.params, self.model
            offset = racing_line(m, margin=p.margin, aggressiveness=p.aggressiveness, band=band)
            curvature, steps = line_curvature(m, offset)
            slope = _slope(offset, m.step)
            ones = np.ones(len(offset))
            speed = speed_profile(curvature, steps, self.band_limits, ones)
            self._lines[command] = Line(offset, curvature, steps, speed, slope, ones)
        return self._lines[command]

    def line_error(self, s: float, track_pos: float, command: str = "follow_line") -> float:
        """m the car at ``distFromStart`` s and ``trackPos`` is left of ``command``'s planned line."""
        return track_pos * self._at(self.model.width, s) / 2 - self._at(self.line(command).offset, s)

    def straight_ahead(self, s: float, v: float) -> bool:
        """True when the line is straighter than :data:`PASS_CURVATURE` from ``s`` over :data:`PASS_TIME` s of
        travel at ``v`` m/s (at least :data:`PASS_PREVIEW` m), sampled every 10 m: room to pass and rejoin."""
        return bool(np.abs(self._curvature_ahead(s, max(PASS_PREVIEW, PASS_TIME * v) + 10.0)).max() < PASS_CURVATURE)

    def next_bend(self, s: float, reach: float = 1000.0) -> int:
        """The side of the line's first bend (curvature of at least :data:`PASS_CURVATURE`) within ``reach`` m
        past ``s``, sampled every 10 m: +1 left, -1 right, 0 none."""
        c = self._curvature_ahead(s, reach)
        bent = np.flatnonzero(np.abs(c) >= PASS_CURVATURE)
        return int(np.sign(c[bent[0]])) if len(bent) else 0

    def _curvature_ahead(self, s: float, reach: float) -> np.ndarray:
        """1/m, the line's curvature every 10 m from ``s`` to ``reach`` m past it (the sample at or before each)."""
        ahead = np.arange(0.0, reach, 10.0) + s
        return self.curvature[((ahead % self.model.length) / self.model.step).astype(int) % len(self.curvature)]

    def planned_lap_time(self) -> float:
        """s, the profile's lap time along the line (no standing start)."""
        return float(np.sum(self.steps / self.speed))

    def _at(self, table: np.ndarray, s: float) -> float:
        m = self.model
        x = (s % m.length) / m.step
        i = int(x)
        f = x - i
        n = len(table)
        return float(table[i % n] * (1 - f) + table[(i + 1) % n] * f)

    def _plan_at(self, s: float, ahead: float) -> tuple[float, float, float, float]:
        """The line to drive at ``s`` (m from the start; ``ahead`` the lookahead point): its offset (m), slope,
        curvature at ``ahead`` (1/m) and speed there (m/s), of the current command's line, or within
        :data:`TRANSITION` m raced of a change the blend of the last one's into it (the slope with the blend's
        own, the lower speed)."""
        new = self.line(self._command)
        values = (self._at(new.offset, s), self._at(new.slope, s), self._at(new.curvature, ahead),
                  self._at(new.speed, ahead))  # fmt: skip
        w = (self._raced - self._switched) / TRANSITION if self._previous is not None else 1.0
        if not 0.0 <= w < 1.0:
            return values
        old = self.line(self._previous)
        before = (self._at(old.offset, s), self._at(old.slope, s), self._at(old.curvature, ahead),
                  self._at(old.speed, ahead))  # fmt: skip
        offset, slope, curvature = (b + w * (a - b) for a, b in zip(values[:3], before[:3]))
        return offset, slope + (values[0] - before[0]) / TRANSITION, curvature, min(values[3], before[3])

    def act(self, scr: Mapping[str, np.ndarray], command: str = "follow_line") -> np.ndarray:
        """(steer, accel-brake) float32 ``(2,)`` for one car's raw fields (NumPy arrays), driving the line of
        ``command`` (:meth:`line`; a traffic command: the racing line, passing as it says)."""
        side, hold = PASS_SIDES.get(command, 0), command == "hold"
        command = "follow_line" if command in TRAFFIC_COMMANDS else command
        p = self.params
        s = float(scr["distFromStart"][0])
        v = max(float(scr["speedX"][0]) / 3.6, 0.0)
        angle, pos = float(scr["angle"][0]), float(scr["trackPos"][0])
        ahead = s + v * p.lookahead
        half = self._at(self.model.width, s) / 2
        d = pos * half
        line, cap = None, None
        raced = scr.get("distRaced")
        if raced is not None:
            if float(raced[0]) < self._raced - 0.5:  # further back than a tick's reversing: a new episode
                self.traffic.reset()  # nothing of the last episode's traffic carries over
                self._command, self._previous = command, None
            self._raced = float(raced[0])
        if command != self._command:
            self._command, self._previous, self._switched = command, self._command, self._raced
        offset, slope, curvature, speed = self._plan_at(s, ahead)
        opponents = scr.get("opponents")
        if opponents is not None and opponents.min() < OPPONENT_RANGE:
            bend = self.next_bend(s) if self.traffic.rules.pass_inside else 0  # only that rule reads it
            line, cap = self.traffic.update(opponents, v, d, half, self.straight_ahead(s, v), offset, bend, side,
                                            hold)  # fmt: skip
        if line is None:
            line = offset
        elif side:  # a commanded side's line may lie across the track: approach it a little at a time
            line = d + max(min(line - d, COMMANDED_SHIFT), -COMMANDED_SHIFT)
        delta = (
            angle
            + math.atan(slope)
            + max(min(math.atan(p.k_lat * (line - d) / max(v, 5.0)), p.max_correction), -p.max_correction)
            + math.atan(p.wheelbase * curvature)
        )
        limits = self.limits
        bound = math.atan(p.wheelbase * limits.grip * (G + limits.downforce * v * v) / max(v * v, 1.0)) + p.max_slip
        steer = min(max(max(min(delta, bound), -bound) / self._lock, -1.0), 1.0)
        target = speed
        gap = (target if cap is None else min(target, cap)) - v
        if gap > 0:
            ab = min(gap * p.throttle_gain, 1.0) * (1.0 - p.corner_throttle_cut * abs(steer))
        else:
            ab = -min(max(-gap - p.brake_margin, 0.0) * p.brake_gain, 1.0)
        return np.array([steer, ab], dtype=np.float32)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        if td.batch_dims:
            raise ValueError(f"the planner drives one car; got a TensorDict of batch size {tuple(td.batch_size)}")
        onehot = td.get(HIGH_LEVEL_COMMAND, None)
        command = self.command_names[int(onehot.argmax())] if onehot is not None else "follow_line"
        return td.set(ACTION, torch.from_numpy(self.act(numpy_fields(td.get(SCR), FIELDS), command)))
