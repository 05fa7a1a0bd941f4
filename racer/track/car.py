"""A model of the car built from a warm-up lap's sensor readings: its gearbox, rev limit and wheels.

    gears = GearProbe()                        # the warm-up's gearbox: finds the rev limit and every gear
    model = fit_car_model(log, car="p406")     # log: CarLog of the warm-up
    model.aids(AidsConfig())                   # the driving aids' gearbox for this car
    model.save(path); CarModel.load(path)

Everything comes from the SCR sensors (``rpm``, ``gear``, ``speedX``, ``wheelSpinVel``), nothing from the
car's files:

- the overall ratio of each forward gear (engine over driven wheel speed, gearbox times differential): the
  median, over the ticks settled in that gear with the engine above idle, of ``rpm / wheel spin`` on the axle
  whose ratio holds steadiest (the driven one);
- the rev limit: the engine speed where it stopped rising at full throttle (TORCS cuts the torque above the
  limiter), the highest rpm of such a plateau;
- the wheel radius: speedX over the spin of the wheels while cruising (no brake, little throttle);
- the top gear: the highest gear the car engaged; the warm-up's :class:`GearProbe` asks for one more and sees
  the car stay;
- grip and downforce from the warm-up's straight-line stop (:class:`BrakeTest`), the acceleration from its
  full-throttle running, the steering's gain from the launch off the grid.

The gearbox then shifts up at :data:`UPSHIFT` of the rev limit and down under :data:`DOWNSHIFT` of it
(dimensionless margins, one pair for every car; they reproduce seed 004's box on car1-ow1; the planner's
``upshift`` parameter may move the first).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from racer.atomic import write_json
from racer.protocol import SCR_RPM_PER_RPM, SENSOR_SLICES, TICK_SECONDS
from racer.track.plan import G

if TYPE_CHECKING:  # the aids are a layer above; a model only fills in their settings
    from racer.transforms.aids import AidsConfig

__all__ = ["BrakeTest", "CarLog", "CarModel", "GearProbe", "LAUNCH_SPEED", "fit_car_model", "steer_probe"]

FORMAT = 1
UPSHIFT = 0.944  # of the rev limit: where the gearbox shifts up (inferno 0.90, olethros 0.98)
DOWNSHIFT = 0.477  # of the rev limit: where it shifts down (at most 0.95 of the upshift over the largest step)
SETTLE_TICKS = 25  # ticks after a gear change before its ratio is read (the shift and the clutch)
LAUNCH_SPEED = 12.0  # m/s: the launch, where the warm-up weaves to read the steering, ends at this speed
IDLE_MARGIN = 1.15  # the engine reads above this times its lowest moving speed (idle) for a ratio sample


@dataclass
class CarLog:
    """The car's readings of a warm-up lap, one row a tick (NumPy arrays).

    Attributes:
        speed: m/s, ``speedX / 3.6``.
        rpm: engine rpm (true rpm, the SCR field over :data:`SCR_RPM_PER_RPM`).
        gear: the gear engaged (``gear``).
        wheel_spin: rad/s, ``(ticks, 4)`` ``wheelSpinVel`` (front left, front right, rear left, rear right).
        angle: rad, ``angle`` (the track axis's direction less the car's).
        accel, brake: the throttle and brake commands that led to this tick, 0 to 1.
        ask: the driver's accel-brake action that led to this tick, -1 to 1 (before traction control).
        steer: the steering command that led to this tick, -1 to 1 (positive left).
        braking_test: True on the ticks of the warm-up's straight-line stop (:class:`BrakeTest`).
    """

    speed: np.ndarray
    rpm: np.ndarray
    gear: np.ndarray
    wheel_spin: np.ndarray
    angle: np.ndarray
    accel: np.ndarray
    brake: np.ndarray
    ask: np.ndarray
    steer: np.ndarray
    braking_test: np.ndarray

    @classmethod
    def from_rows(cls, obs: np.ndarray, sent: np.ndarray, braking_test: np.ndarray) -> "CarLog":
        """From the raw sensor vectors (``(ticks, n)``), the commands that led to each (``(ticks, 4)``: accel,
        brake, steer and the driver's accel-brake) and the brake test's flags."""
        col = {name: obs[:, SENSOR_SLICES[name]][:, 0] for name in ("speedX", "rpm", "gear", "angle")}
        sent = np.asarray(sent, dtype=np.float64)
        return cls(
            speed=col["speedX"] / 3.6, rpm=col["rpm"] / SCR_RPM_PER_RPM, gear=np.rint(col["gear"]).astype(np.int64),
            wheel_spin=obs[:, SENSOR_SLICES["wheelSpinVel"]], angle=col["angle"], accel=sent[:, 0], brake=sent[:, 1],
            steer=sent[:, 2], ask=sent[:, 3],
            braking_test=np.asarray(braking_test, dtype=bool),
        )  # fmt: skip


@dataclass(frozen=True)
class CarModel:
    """What the warm-up learned of one car.

    Attributes:
        car: the car's name (``race.car``).
        rev_limit: rpm where the engine's torque is cut.
        ratios: engine over driven-wheel speed in each forward gear, gear 1 first (its length: the top gear).
        wheel_radius: m, the wheels' rolling radius.
        driven: ``"front"``, ``"rear"`` or ``"all"``: the axle(s) the engine drives.
        grip: the braking deceleration at low speed over g (the tyres' friction on this surface).
        downforce: 1/m, how the braking grows with speed: deceleration ``grip (g + downforce v^2)``.
        accel: m/s^2, full-throttle acceleration extrapolated to standstill (the fit ``accel (1 - v / top)``,
            ``top`` the :attr:`top_speed`).
        steer_gain: rad/m per unit of steering command: the path's curvature the wheels give at low speed
            (no slip: ``tan(wheel angle) / wheelbase``), read off the launch from the grid.
    """

    car: str
    rev_limit: float
    ratios: tuple[float, ...]
    wheel_radius: float
    driven: str
    grip: float
    downforce: float
    accel: float
    steer_gain: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "ratios", tuple(float(r) for r in self.ratios))
        if not self.ratios or any(r <= 0 for r in self.ratios):
            raise ValueError(f"car model of {self.car}: gear ratios {self.ratios} must be positive, one per gear")
        for name in ("rev_limit", "wheel_radius", "grip", "accel", "steer_gain"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"car model of {self.car}: {name}={value} must be a positive number")

    @property
    def top_gear(self) -> int:
        return len(self.ratios)

    @property
    def top_speed(self) -> float:
        """km/h in the top gear at the rev limit (drag may hold the car under it)."""
        return _top_speed(self.rev_limit, self.ratios, self.wheel_radius) * 3.6

    def aids(self, base: AidsConfig, upshift: float = UPSHIFT, downshift: float = DOWNSHIFT) -> AidsConfig:
        """``base`` with this car's gearbox: up at ``upshift`` of the rev limit, down under ``downshift`` of it
        (at most 0.95 of the upshift rpm over the largest step between two gears, so that a downshift never
        lands above the upshift), gears 1 to the top; the wheel radius for the ABS; traction control on the driven wheels."""
        steps = [a / b for a, b in zip(self.ratios, self.ratios[1:])] or [1.0]
        down = min(downshift, 0.95 * upshift / max(steps))
        return base.with_overrides(
            upshift_rpm=upshift * self.rev_limit, downshift_rpm=down * self.rev_limit, max_gear=self.top_gear,
            wheel_radius=self.wheel_radius, driven=self.driven,
        )  # fmt: skip

    def save(self, path: Path) -> Path:
        write_json(Path(path), {"format": FORMAT, **asdict(self)})
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> "CarModel":
        """Read a saved model; a file of another format or with bad values is a ValueError naming it."""
        try:
            data = json.loads(Path(path).read_text())
            if data.pop("format", None) != FORMAT:
                raise ValueError(f"not a car model of format {FORMAT}")
            return cls(**data)
        except (OSError, TypeError, ValueError, json.JSONDecodeError) as e:
            raise ValueError(f"car model {path} is damaged or stale ({e})") from None


def fit_car_model(log: CarLog, car: str) -> CarModel:
    """The :class:`CarModel` of the car that drove ``log``.

    Raises:
        ValueError: naming what the log lacks: a gear driven long enough to read its ratio, a rev-limit
            plateau, cruising for the wheels' radius, the brake test or full-throttle running.
    """
    moving = log.speed > 3.0
    if not moving.any():
        raise ValueError(f"{car}: the warm-up log never moved; no car model")
    idle = float(log.rpm[log.rpm > 0].min())  # the engine at rest on the grid
    settled = _settled(log.gear)
    spin = np.abs(log.wheel_spin)
    axles = {"front": spin[:, 0:2].mean(1), "rear": spin[:, 2:4].mean(1)}
    ratios: dict[str, list[float]] = {"front": [], "rear": []}
    spreads: dict[str, list[float]] = {"front": [], "rear": []}
    gears = sorted({int(g) for g in log.gear[moving] if g >= 1})
    read = []
    for g in gears:
        rows = settled & (log.gear == g) & moving & (log.rpm > IDLE_MARGIN * idle)
        if rows.sum() < 10:
            break  # a gear passed through too fast to read, and every gear above it
        read.append(g)
        for axle, w in axles.items():
            r = log.rpm[rows] * 2 * np.pi / 60 / np.maximum(w[rows], 1e-3)
            ratios[axle].append(float(np.median(r)))
            q75, q25 = np.percentile(r, [75, 25])
            spreads[axle].append(float((q75 - q25) / np.median(r)))
    if not read or read != list(range(1, len(read) + 1)):
        raise ValueError(f"{car}: the warm-up read no ratio for gear(s) {sorted(set(range(1, max(gears, default=1) + 1)) - set(read))}")
    front, rear = np.mean(spreads["front"]), np.mean(spreads["rear"])
    driven = "all" if max(front, rear) < 0.01 else ("front" if front < rear else "rear")
    chosen = ratios["rear" if driven == "rear" else "front"]
    cruise = moving & (log.brake == 0) & (log.accel < 0.3) & settled
    if cruise.sum() < 10:
        raise ValueError(f"{car}: the warm-up never cruised long enough to read the wheels' radius")
    free = spin[:, 2:4] if driven == "front" else spin[:, 0:2]
    radius = float(np.median(log.speed[cruise] / np.maximum(free[cruise].mean(1), 1e-3)))
    grip, downforce = _braking(log, car)
    rev_limit = _rev_limit(log, car, idle)
    accel = _acceleration(log, car, settled, _top_speed(rev_limit, chosen, radius), rev_limit)
    return CarModel(
        car=car, rev_limit=rev_limit, ratios=tuple(chosen), wheel_radius=radius, driven=driven, grip=grip,
        downforce=downforce, accel=accel, steer_gain=_steer_gain(log, car),
    )  # fmt: skip


def _top_speed(rev_limit: float, ratios, wheel_radius: float) -> float:
    """m/s in the top gear (the last of ``ratios``) at ``rev_limit`` rpm."""
    return rev_limit * 2 * np.pi / 60 / ratios[-1] * wheel_radius


def _rate(speed: np.ndarray) -> np.ndarray:
    """m/s^2, the speed's central difference (one-sided at the ends)."""
    return np.gradient(speed, TICK_SECONDS)


def _braking(log: CarLog, car: str, onset: int = 5) -> tuple[float, float]:
    """(grip, downforce) from the brake test: the deceleration ``grip (g + downforce v^2)`` through two points,
    the medians (of v^2 and of the deceleration) of its faster and of its slower half, over its ticks above 3 m/s
    from the ``onset``-th on (the brakes take hold); medians, since a bumpy surface shakes the deceleration."""
    test = np.flatnonzero(log.braking_test)[onset:]
    rows = test[log.speed[test] > 3.0]
    if len(rows) < 20:
        raise ValueError(f"{car}: the warm-up's brake test did not run (it needs a straight at the speed cap)")
    decel = -_rate(log.speed)[rows]
    v2 = log.speed[rows] ** 2
    fast = v2 >= np.median(v2)
    (x1, y1), (x0, y0) = ((np.median(v2[m]), np.median(decel[m])) for m in (fast, ~fast))
    slope = max((y1 - y0) / max(x1 - x0, 1e-6), 0.0)
    c0 = y0 - slope * x0
    if c0 <= 0:
        raise ValueError(f"{car}: the brake test measured no deceleration ({c0:.2f} m/s^2 at standstill)")
    return float(c0 / G), float(slope * G / c0)


def _acceleration(log: CarLog, car: str, settled: np.ndarray, top: float, rev_limit: float) -> float:
    """m/s^2: ``accel`` of ``a = accel (1 - v / top)`` (``top`` m/s) by least squares over the ticks where the
    driver asked full throttle (traction control may cut it: the acceleration the car reaches) for the last 10
    ticks, with no brake within 10 ticks (the speed cap), in a settled gear under its limiter, steering
    straight."""
    def spread(flags: np.ndarray, reach: int) -> np.ndarray:
        return np.convolve(flags.astype(float), np.ones(2 * reach + 1), mode="same") > 0

    rows = (~spread(log.ask < 0.95, 10) & ~spread(log.brake > 0, 10) & settled & (log.rpm < 0.97 * rev_limit)
            & (np.abs(log.steer) < 0.1) & (log.speed > 5.0) & ~log.braking_test)  # fmt: skip
    if rows.sum() < 20:
        raise ValueError(f"{car}: the warm-up ran too little at full throttle ({rows.sum()} ticks) to read the engine")
    x = 1.0 - log.speed[rows] / top
    accel = float(np.sum(_rate(log.speed)[rows] * x) / np.sum(x * x))
    if accel <= 0:
        raise ValueError(f"{car}: full throttle measured no acceleration ({accel:.2f} m/s^2)")
    return accel


def _steer_gain(log: CarLog, car: str) -> float:
    """rad/m per unit of steering: the yaw rate over the speed over the steering command that turned the car
    (the previous tick's), median over the launch (until the car first reaches :data:`LAUNCH_SPEED`) at 2 m/s
    or more with a command over 0.03 (the warm-up weaves there: :func:`steer_probe`). The grid stands on a
    straight, so the yaw rate is the change of ``angle``."""
    fast = np.flatnonzero(log.speed >= LAUNCH_SPEED)
    launch = np.arange(len(log.speed)) < (fast[0] if len(fast) else len(log.speed))
    yaw = -np.gradient(log.angle, TICK_SECONDS)
    command = np.concatenate([[0.0], log.steer[:-1]])
    rows = launch & (log.speed > 2.0) & (np.abs(command) > 0.03)
    if rows.sum() < 10:
        raise ValueError(f"{car}: the launch steered too little ({rows.sum()} ticks) to read the steering")
    gain = float(np.median(yaw[rows] / log.speed[rows] / command[rows]))
    if gain <= 0:
        raise ValueError(f"{car}: the steering turned the car the wrong way ({gain:.4f} rad/m per unit)")
    return gain


def steer_probe(tick: int, amplitude: float = 0.1, period: int = 25) -> float:
    """The warm-up's weave during the launch, added to the steering: ``amplitude`` of command, a sine of
    ``period`` ticks."""
    return amplitude * float(np.sin(2 * np.pi * tick / period))


def _settled(gear: np.ndarray) -> np.ndarray:
    """True at the ticks at least :data:`SETTLE_TICKS` after the last gear change."""
    tick = np.arange(len(gear))
    changed = np.concatenate([[False], np.diff(gear) != 0])
    return tick - np.maximum.accumulate(np.where(changed, tick, 0)) >= SETTLE_TICKS


def _rev_limit(log: CarLog, car: str, idle: float, window: int = 10) -> float:
    """rpm of the highest plateau at full throttle: ``window`` ticks in one gear, throttle at least 0.9, the
    engine within 1 % of one speed and above twice ``idle`` (an engine held at idle reads level too)."""
    best = None
    for i in range(window, len(log.rpm)):
        seg = slice(i - window, i)
        rpm = log.rpm[seg]
        if (log.accel[seg] >= 0.9).all() and (log.gear[seg] == log.gear[i - 1]).all() and log.gear[i - 1] >= 1 \
                and rpm.max() - rpm.min() < 0.01 * rpm.max() and rpm.min() > 2.0 * idle:  # fmt: skip
            best = max(best or 0.0, float(rpm.max()))
    if best is None:
        raise ValueError(f"{car}: the warm-up never held the engine at its rev limiter (full throttle, rpm level)")
    return best


class GearProbe:
    """The warm-up's gearbox, in phases:

    1. first gear until the engine sits at its limiter: full throttle, rpm within 1 % for ``window`` ticks and
       above ``2 x`` idle (the lowest rpm seen; an engine held at idle reads level too);
    2. the sweep, until the top gear is known: while cruising (not at full throttle), once a gear has been
       held :data:`SETTLE_TICKS` + ``window`` ticks, up into the next one whenever that would turn above
       ``sweep x`` idle (the step from the gear below predicts by how much the rpm falls); a gear asked for
       above the highest read that does not engage is the top;
    3. during the sweep, otherwise: up at :data:`UPSHIFT` of the limit; at full throttle (its average over
       :data:`SETTLE_TICKS`: not while the speed cap holds the car) down when the gear below (its rpm per m/s
       as read) would turn under ``pull`` of the upshift rpm; down near idle;
    4. once the top gear is known: up at :data:`UPSHIFT` of the limit, down under :data:`DOWNSHIFT` of it.

    Call it every tick with the engaged gear, the true rpm, the speed (m/s) and the throttle the driver asks
    for (before traction control); it returns the gear to command. ``limit`` and ``top`` hold what it found (None until then).
    """

    def __init__(self, window: int = 10, sweep: float = 1.3, pull: float = 0.8) -> None:
        self.window, self.sweep, self.pull = window, sweep, pull
        self.limit: float | None = None
        self.top: int | None = None
        self.idle = float("inf")
        self._recent: list[float] = []
        self._per_speed: dict[int, list[float]] = {}  # gear -> rpm per m/s, settled ticks
        self._gear, self._held = 0, 0
        self._asked: int | None = None
        self._waited = 0  # ticks since the gear above was asked for
        self._throttle = 0.0  # the throttle's moving average over about SETTLE_TICKS

    def __call__(self, gear: int, rpm: float, speed: float, accel: float) -> int:
        self.idle = min(self.idle, rpm)
        self._throttle += (accel - self._throttle) / SETTLE_TICKS
        self._held = self._held + 1 if gear == self._gear else 0
        self._gear = gear
        if gear < 1:
            return 1
        if self._held >= SETTLE_TICKS and speed > 3.0:
            self._per_speed.setdefault(gear, []).append(rpm / speed)
        if self.limit is None:
            level = accel >= 0.9 and gear == 1 and rpm > 2.0 * self.idle
            self._recent = (self._recent + [rpm])[-self.window :] if level else []
            if len(self._recent) == self.window and max(self._recent) - min(self._recent) < 0.01 * max(self._recent):
                self.limit = max(self._recent)
            return 1
        if self._asked is not None:  # asked for a gear above: engaged, or the car has none
            self._waited += 1
            if gear == self._asked:
                self._asked = None
            elif self._waited >= SETTLE_TICKS:
                self.top, self._asked = gear, None
            else:
                return self._asked
        pulling = self._throttle >= 0.9  # at full throttle the gear that pulls hardest; cruising, the sweep's holds
        step = self._step(gear)
        if self.top is None and not pulling and self._held >= SETTLE_TICKS + self.window \
                and step is not None and rpm / step > self.sweep * self.idle:  # fmt: skip
            if gear == max(self._per_speed):
                self._asked, self._waited = gear + 1, 0
            return gear + 1
        if rpm > UPSHIFT * self.limit and gear != self.top:
            return gear + 1
        if self.top is not None:  # every gear read: the car model's box
            return gear - 1 if gear > 1 and rpm < DOWNSHIFT * self.limit else gear
        below, now = self._rate(gear - 1), self._rate(gear)
        if pulling and gear > 1 and below is not None and now is not None \
                and rpm * below / now < self.pull * UPSHIFT * self.limit:  # fmt: skip
            return gear - 1
        if gear > 1 and rpm < 1.1 * self.idle:
            return gear - 1
        return gear

    def _rate(self, gear: int) -> float | None:
        """rpm per m/s read in ``gear`` (the median of its settled ticks), None before it was read."""
        values = self._per_speed.get(gear)
        return float(np.median(values[-50:])) if values and len(values) >= self.window else None

    def _step(self, gear: int) -> float | None:
        """How much the rpm falls from ``gear`` to the next one, guessed from the step into ``gear`` (gear 1:
        none yet, so the step is 1.5)."""
        if gear == 1:
            return 1.5
        below, now = self._rate(gear - 1), self._rate(gear)
        return below / now if below is not None and now is not None else None


class BrakeTest:
    """The warm-up's one straight-line stop, for the car's grip: once ``ready``, at the first tick at
    ``from_speed`` m/s or more with the road straight ahead (the forward beam at least ``clear`` m, the car
    within 0.1 rad of the axis), full brake until the speed falls to 0.3 of that, 200 ticks pass or the forward beam falls
    under ``clear / 4``.

    Call it every tick; True means brake fully now. ``ticks`` counts the test's ticks.
    """

    def __init__(self, from_speed: float, clear: float = 150.0) -> None:
        self.from_speed, self.clear = from_speed, clear
        self.state, self.ticks, self._v0 = "waiting", 0, 0.0

    def __call__(self, ready: bool, speed: float, ahead: float, angle: float) -> bool:
        if self.state == "waiting" and ready and speed >= self.from_speed and ahead >= self.clear and abs(angle) < 0.1:
            self.state, self._v0 = "braking", speed
        if self.state == "braking":
            if speed < 0.3 * self._v0 or self.ticks >= 200 or ahead < self.clear / 4:
                self.state = "done"
            else:
                self.ticks += 1
                return True
        return False
