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

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from racer.envs import RaceConfig, TerminationConfig, TorcsEnvConfig
from racer.envs.torcs import protocol
from racer.envs.torcs_lane import TorcsLane
from racer.evaluation.laps import LapResult, attempt_race, drive, lane_commands, lane_steps
from racer.teacher import Teacher, TeacherParams
from racer.teacher.controller import FIELDS as TEACHER_FIELDS
from racer.transforms.aids import AidsConfig

FAILURE = 1000.0
SCORES = ("best", "first")


@dataclass(frozen=True)
class TrialConditions:
    """A trial: a race plus its score.

    Attributes:
        race: the race; its ``laps`` laps are driven (3 by default, fuel and
            damage factor 1: scoring conditions).
        score: ``"best"`` lap or the ``"first"`` (standing-start) lap.
        max_ticks: bail-out for a car that is slow but never stuck, ticks.
    """

    race: RaceConfig = field(default_factory=lambda: RaceConfig(laps=3))
    score: str = "best"
    max_ticks: int = 20_000

    def __post_init__(self) -> None:
        if self.score not in SCORES:
            raise ValueError(f"trial.score={self.score!r}: choose one of {SCORES}")

    @property
    def scored_laps(self) -> int:
        """Laps the attempt drives: all of them for ``"best"``, the standing-start lap for ``"first"``."""
        return 1 if self.score == "first" else self.race.laps

    def env_config(self, port: int) -> TorcsEnvConfig:
        """The trial's env on ``port``: the attempt's race, the clean-lap rule, and the race rather than
        the env's 180 s truncation as the time limit."""
        termination = TerminationConfig.clean_laps(max_ticks=self.max_ticks)
        return TorcsEnvConfig(race=attempt_race(self.race), port=port, termination=termination)


def score(result: LapResult, how: str) -> float:
    """The trial's score (lower is better): the best or the first lap; an attempt without a lap
    scores ``FAILURE - metres driven / 100``."""
    if not result.laps:
        return FAILURE - result.distance / 100.0
    return min(result.laps) if how == "best" else result.laps[0]


def teacher_commands(teacher: Teacher, aids: AidsConfig, lane: TorcsLane) -> Callable[[np.ndarray], protocol.Command]:
    """The teacher through ``aids`` as a function of the lane's raw sensor vector (NumPy throughout)."""
    return lane_commands(lambda scr: teacher.act(scr, lane.track_length), aids, TEACHER_FIELDS)


def run_trial(params: TeacherParams, port: int, cond: TrialConditions) -> LapResult:
    """Race the teacher once on ``port`` (synchronous server; deterministic).

    The trial drives a :class:`racer.envs.TorcsLane` (TorcsEnv's core: the same
    race, reward, lap detection and end predicates) with the teacher's and the
    aids' NumPy functions (the ones behind ``Teacher`` and the DrivingAids
    transform) on the parameters' own aids, without TorchRL's per-step
    machinery (``benchmarks/tune_trial.py`` compares the two paths).
    """
    lane = TorcsLane(cond.env_config(port), port)
    try:
        act = teacher_commands(Teacher(params), params.aids(), lane)
        return drive(lane_steps(lane, act), laps=cond.scored_laps)
    finally:
        lane.close()
