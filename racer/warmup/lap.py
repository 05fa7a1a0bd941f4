"""The warm-up lap: a safe controller drives one lap while the sensors are logged, then the track and the car
are modelled.

    track_log, car_log = drive_warmup(lane)       # a TorcsLane; TORCS starts if needed
    model = fit_track_model(track_log, name="road/corkscrew")
    car = fit_car_model(car_log, car="car1-ow1")

The controller is the hand-set analytic teacher (``racer.teacher``, no
per-track knobs) with its speed held under ``speed_cap`` km/h: slow enough to
stay on a road circuit, and every metre gets several ticks of readings. It
reads only the SCR fields, and it drives so that the car can be modelled too
(:mod:`racer.track.car`):

- off the grid it weaves (:func:`racer.track.car.steer_probe`, until
  :data:`racer.track.car.LAUNCH_SPEED`): the steering's gain;
- its gearbox is :class:`racer.track.car.GearProbe`: first gear up to the rev
  limiter (the cap lifted to ``probe_cap`` times itself until then; first
  gear bounds the speed), then every gear in turn at low revs;
- on the first straight at 0.85 of the cap (of :data:`BRAKE_TEST_SPEED` at
  most) it brakes to 0.3 of that speed (:class:`racer.track.car.BrakeTest`):
  the grip.

:func:`warmup_with_retries` drives again ``retry_factor`` slower each time a
lap does not complete (and says so), and raises :class:`WarmupFailed` with
the track, where the car stopped and the setting to change when none does.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from racer import protocol
from racer.envs.torcs_env import commands_from
from racer.envs.torcs_lane import TorcsLane
from racer.laps import drive, lane_steps
from racer.teacher import Teacher
from racer.teacher.controller import FIELDS as TEACHER_FIELDS
from racer.track.car import LAUNCH_SPEED, BrakeTest, CarLog, GearProbe, steer_probe
from racer.track.model import WarmupLog
from racer.transforms.aids import AIDS_FIELDS, AidsConfig, aids_command

__all__ = ["WarmupFailed", "drive_warmup", "warmup_with_retries"]

_SLICES = protocol.SENSOR_SLICES
_LOGGED = ("distFromStart", "distRaced", "angle", "trackPos", "track")
_READ = sorted(set(TEACHER_FIELDS) | set(AIDS_FIELDS))
MIN_SPEED_CAP = 30.0  # km/h: the slowest warm-up tried
BRAKE_TEST_SPEED = 120.0  # km/h: the brake test starts at 0.85 of this or of the speed cap, the lower


class WarmupFailed(RuntimeError):
    """A warm-up lap that did not complete, with a message naming the track, where it failed and what to do."""


def drive_warmup(lane: TorcsLane, speed_cap: float = 120.0, max_ticks: int = 60_000,
                 probe_cap: float = 1.3) -> tuple[WarmupLog, CarLog]:  # fmt: skip
    """Drive ``lane`` from a standing start until one full lap is done (the start line crossed twice) and
    return the readings of every tick: the track's and the car's.

    Raises:
        WarmupFailed: the lap did not complete (the car left the track, stopped, or ``max_ticks`` passed).
    """
    teacher = Teacher()
    probe = GearProbe()
    brake_test = BrakeTest(from_speed=0.85 * min(speed_cap, BRAKE_TEST_SPEED) / 3.6)
    aids = AidsConfig(max_gear=int(protocol.SENSORS["gear"].high))
    rows: list[np.ndarray] = []
    sent: list[tuple[float, float, float, float]] = []
    tested: list[bool] = []
    launched = False  # the car has reached LAUNCH_SPEED

    def command(flat: np.ndarray) -> protocol.Command:
        nonlocal launched
        scr = {name: flat[_SLICES[name]].astype(np.float32) for name in _READ}
        action = teacher.act(scr, lane.track_length or 1.0)
        kmh = float(scr["speedX"][0])
        cap = speed_cap * (probe_cap if probe.limit is None else 1.0)  # in first gear: under its limiter's speed
        if kmh > cap:  # hold the cap: brake in proportion to the overspeed
            action[1] = min(float(action[1]), -min(0.1 * (kmh - cap), 1.0))
        testing = brake_test(probe.limit is not None, kmh / 3.6, float(scr["track"][9]), float(scr["angle"][0]))
        if testing:
            action[1] = -1.0
        out = aids_command(action, scr, aids)
        launched = launched or kmh / 3.6 >= LAUNCH_SPEED
        if not launched:  # weave off the grid: the steering's gain
            out["steer"] = out["steer"] + np.float32(steer_probe(len(sent)))
        rpm = float(scr["rpm"][0]) / protocol.SCR_RPM_PER_RPM
        gear = probe(int(round(float(scr["gear"][0]))), rpm, kmh / 3.6, float(action[1]))
        out["gear"] = np.array([min(gear, aids.max_gear)], dtype=np.int64)
        sent.append((float(out["accel"][0]), float(out["brake"][0]), float(out["steer"][0]), float(action[1])))
        tested.append(testing)
        return commands_from(out, 1)[0]

    result = drive(lane_steps(lane, command), laps=1, max_ticks=max_ticks, on_tick=lambda step: rows.append(step.data.obs))
    if not result.complete:
        raise WarmupFailed(
            f"the warm-up lap did not complete ({result.outcome} after {result.ticks} ticks, {result.distance:.0f} m "
            f"into the lap) at speed_cap {speed_cap:g} km/h"
        )
    flats = np.stack(rows)
    col = {name: flats[:, _SLICES[name]] for name in _LOGGED}
    track = WarmupLog(
        dist_from_start=col["distFromStart"][:, 0], dist_raced=col["distRaced"][:, 0], angle=col["angle"][:, 0],
        track_pos=col["trackPos"][:, 0], track=col["track"],
    )  # fmt: skip
    return track, CarLog.from_rows(flats, np.array(sent[: len(rows)]), np.array(tested[: len(rows)]))


def warmup_with_retries(
    drive_once: Callable[[float], tuple[WarmupLog, CarLog]], track: str, speed_cap: float = 120.0,
    retry_factor: float = 0.75, tries: int = 4, say: Callable[[str], None] = print,
) -> tuple[WarmupLog, CarLog]:  # fmt: skip
    """``drive_once(speed_cap)`` until a lap completes, each retry ``retry_factor`` slower (down to
    :data:`MIN_SPEED_CAP` km/h, at most ``tries`` laps), saying so through ``say``.

    Raises:
        WarmupFailed: no lap completed; the message names ``track``, the last failure and ``planner.warmup_speed``.
    """
    cap = speed_cap
    for attempt in range(1, tries + 1):
        try:
            return drive_once(cap)
        except WarmupFailed as e:
            slower = max(cap * retry_factor, MIN_SPEED_CAP)
            if attempt == tries or slower >= cap:
                raise WarmupFailed(
                    f"{track}: {e}; {attempt} warm-up lap(s) failed down to {cap:g} km/h. Set a lower "
                    "planner.warmup_speed (km/h), or check that the car can lap this track at all"
                ) from None
            say(f"{track}: {e}; driving the warm-up again at {slower:g} km/h")
            cap = slower
    raise AssertionError("unreachable")

