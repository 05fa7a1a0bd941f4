"""The warm-up lap: a safe controller drives one lap while the range finders are logged, then the track is modelled.

    log = drive_warmup(lane)                      # a TorcsLane; TORCS starts if needed
    model = fit_track_model(log, name="road/corkscrew")

The controller is the hand-set analytic teacher (``racer.teacher``, no
per-track knobs) with its speed held under ``speed_cap`` km/h: slow enough to
stay on any road circuit, and every metre gets several ticks of readings.
It reads only the SCR fields.
"""

from __future__ import annotations

import numpy as np

from racer.envs.torcs import protocol
from racer.envs.torcs_lane import TorcsLane
from racer.evaluation.laps import drive, lane_commands, lane_steps
from racer.teacher import Teacher
from racer.teacher.controller import FIELDS as TEACHER_FIELDS
from racer.track.model import WarmupLog
from racer.transforms.aids import AidsConfig

__all__ = ["drive_warmup"]

_SLICES = protocol.SENSOR_SLICES
_LOGGED = ("distFromStart", "distRaced", "angle", "trackPos", "track")


def drive_warmup(lane: TorcsLane, speed_cap: float = 120.0, max_ticks: int = 60_000) -> WarmupLog:
    """Drive ``lane`` from a standing start until one full lap is done (the start line crossed twice) and
    return the readings of every tick.

    Raises:
        RuntimeError: the lap did not complete (the car left the track, stopped, or ``max_ticks`` passed).
    """
    teacher = Teacher()
    rows: list[np.ndarray] = []

    def act(scr: dict[str, np.ndarray]) -> np.ndarray:
        action = teacher.act(scr, lane.track_length or 1.0)
        over = float(scr["speedX"][0]) - speed_cap
        if over > 0:  # hold the cap: brake in proportion to the overspeed
            action[1] = min(float(action[1]), -min(0.1 * over, 1.0))
        return action

    command = lane_commands(act, AidsConfig(), TEACHER_FIELDS)
    result = drive(lane_steps(lane, command), laps=1, max_ticks=max_ticks, on_tick=lambda step: rows.append(step.data.obs))
    if not result.complete:
        raise RuntimeError(
            f"the warm-up lap did not complete ({result.outcome} after {result.ticks} ticks, {result.distance:.0f} m); "
            f"lower speed_cap (now {speed_cap} km/h)"
        )
    flats = np.stack(rows)
    col = {name: flats[:, _SLICES[name]] for name in _LOGGED}
    return WarmupLog(
        dist_from_start=col["distFromStart"][:, 0], dist_raced=col["distRaced"][:, 0], angle=col["angle"][:, 0],
        track_pos=col["trackPos"][:, 0], track=col["track"],
    )  # fmt: skip
