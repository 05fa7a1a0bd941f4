"""One teacher trial: a headless race of the teacher with given parameters, and its score.

A trial drives ``laps`` laps from a standing start through the driving aids
(built from the parameters' own aids knobs, as on every path) and is scored by
its best clean lap or by its standing-start lap. A car that leaves the track,
spins, crashes or stops making progress ends the race there (TorcsEnv's
predicates; the stuck detector is the no-progress bail-out): the lap it was on
fails and the laps completed before it still count. A trial without a clean
(first) lap is a *failure*: it scores ``FAILURE - metres driven / 100``, so the
search still prefers attempts that got further, and it never crashes the study.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racer.envs import EndReason, RaceConfig, TerminationConfig, TorcsEnvConfig
from racer.envs.torcs import protocol
from racer.envs.torcs_env import commands_from
from racer.envs.torcs_lane import TorcsLane
from racer.teacher import Teacher, TeacherParams
from racer.teacher.controller import FIELDS as TEACHER_FIELDS
from racer.transforms.aids import AIDS_FIELDS, aids_command

FAILURE = 1000.0
_SLICES = protocol.SENSOR_SLICES
_FIELDS = sorted(set(TEACHER_FIELDS) | set(AIDS_FIELDS))
_DIST_RACED = _SLICES["distRaced"].start
_TRACK_POS = _SLICES["trackPos"].start
SCORES = ("best", "first")


@dataclass(frozen=True)
class TrialConditions:
    """Race conditions and scoring of a trial.

    Attributes:
        laps: laps of the race (3 by default).
        score: ``"best"`` lap or the ``"first"`` (standing-start) lap.
        fuel_factor, damage_factor: 1 = scoring conditions (the default).
        track, category, car: the race.
        max_ticks: bail-out for a car that is slow but never stuck, ticks.
    """

    laps: int = 3
    score: str = "best"
    fuel_factor: float = 1.0
    damage_factor: float = 1.0
    track: str = "corkscrew"
    category: str = "road"
    car: str = "car1-ow1"
    max_ticks: int = 20_000

    def __post_init__(self) -> None:
        if self.score not in SCORES:
            raise ValueError(f"score={self.score!r}: choose one of {SCORES}")
        if self.laps < 1:
            raise ValueError(f"laps={self.laps}: a trial needs at least one lap")


@dataclass
class TrialResult:
    """Lap times of the trial, the end reason when it failed, metres driven, and the score (lower is better)."""

    laps: list[float]
    failure: str | None
    distance: float

    def score(self, how: str) -> float:
        if not self.laps:
            return FAILURE - self.distance / 100.0
        return min(self.laps) if how == "best" else self.laps[0]


def run_trial(params: TeacherParams, port: int, cond: TrialConditions) -> TrialResult:
    """Race the teacher once on ``port`` (synchronous server; deterministic).

    The trial drives a :class:`racer.envs.TorcsLane` (TorcsEnv's core: the same
    race, reward, lap detection and end predicates) directly, with the
    teacher's and the aids' NumPy functions (the ones behind ``Teacher`` and
    the DrivingAids transform) on the parameters' own aids, without TorchRL's
    per-step machinery (``benchmarks/tune_trial.py`` compares the two paths).
    """
    race = RaceConfig(
        track=cond.track, category=cond.category, car=cond.car, laps=cond.laps + 1, races=1,
        fuel_factor=cond.fuel_factor, damage_factor=cond.damage_factor,
    )  # fmt: skip
    # the race itself is the time limit: the env's 180 s truncation would cut a 3-lap race
    config = TorcsEnvConfig(race=race, port=port, termination=TerminationConfig(max_ticks=cond.max_ticks))
    lane = TorcsLane(config, port)
    teacher, aids = Teacher(params), params.aids()
    wanted = 1 if cond.score == "first" else cond.laps
    laps: list[float] = []
    failure, distance = None, 0.0
    try:
        flat = lane.start_episode()
        for _ in range(cond.max_ticks):
            values = flat.astype(np.float32)  # float32, as under ("scr", NAME) on every other path
            scr = {name: values[_SLICES[name]] for name in _FIELDS}
            lane.send(commands_from(aids_command(teacher.act(scr), scr, aids), 1)[0])
            tick = lane.receive()
            flat = tick.obs
            distance = float(flat[_DIST_RACED])
            if tick.lap_time > 0:
                laps.append(tick.lap_time)
                if len(laps) >= wanted:
                    break
            if abs(flat[_TRACK_POS]) > 1:
                failure = "off track"  # a clean lap never leaves the track
                break
            if tick.reason != EndReason.NONE:
                failure = tick.reason.name
                break
        else:
            failure = "tick limit"
    finally:
        lane.close()
    return TrialResult(laps, failure, distance)
