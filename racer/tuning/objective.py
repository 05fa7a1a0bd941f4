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

import gc
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from racer.envs import RaceConfig, TerminationConfig, TorcsEnvConfig
from racer import protocol
from racer.envs.torcs_lane import TorcsLane
from racer.laps import LapResult, attempt_race, drive, lane_commands, lane_steps
from racer.teacher import Teacher, TeacherParams
from racer.teacher.controller import FIELDS as TEACHER_FIELDS
from racer.teacher.practice import check_practice_slide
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
        tracks: the trial races ``race`` on each of these tracks (same
            category); empty: on ``race.track`` alone.
        cars: ... and with each of these cars, every track with every car (the planner's car model is each
            car's own); empty: ``race.car`` alone.
        track_cache: the planner's track models (None: ~/.cache/racer/tracks).
        damage_penalty: s added to a lap per point of damage the car took in the race (0: damage is free),
            so that a study prefers clean laps to slightly faster ones that touch a wall.
        practice: the planner's practice laps on each track before its scored race
            (:func:`racer.teacher.practice.practise`; the teacher has none).
        practice_slide: deg of slip angle beyond which a practice tick is trouble (0: slides are not looked at).
    """

    race: RaceConfig = field(default_factory=lambda: RaceConfig(laps=3))
    score: str = "best"
    max_ticks: int = 20_000
    tracks: tuple[str, ...] = ()
    cars: tuple[str, ...] = ()
    track_cache: str | None = None
    damage_penalty: float = 0.0
    practice: int = 0
    practice_slide: float = 0.0

    def __post_init__(self) -> None:
        if self.score not in SCORES:
            raise ValueError(f"trial.score={self.score!r}: choose one of {SCORES}")
        if self.practice < 0:
            raise ValueError(f"trial.practice={self.practice}: give a number of practice laps, >= 0")
        check_practice_slide(self.practice_slide, "trial.practice_slide")
        if not self.damage_penalty >= 0:
            raise ValueError(f"trial.damage_penalty={self.damage_penalty}: give seconds per damage point, >= 0")

    def races(self) -> list[RaceConfig]:
        """The trial's races: ``race`` on each of ``tracks`` (or on its own track) with each of ``cars`` (or its
        own car)."""
        return [replace(self.race, track=t, car=c) for t in self.tracks or (self.race.track,)
                for c in self.cars or (self.race.car,)]  # fmt: skip

    @property
    def scored_laps(self) -> int:
        """Laps the attempt drives: all of them for ``"best"``, the standing-start lap for ``"first"``."""
        return 1 if self.score == "first" else self.race.laps

    def env_config(self, port: int) -> TorcsEnvConfig:
        """The trial's env on ``port``: the attempt's race, the clean-lap rule, and the race rather than
        the env's 180 s truncation as the time limit."""
        termination = TerminationConfig.clean_laps(max_ticks=self.max_ticks)
        return TorcsEnvConfig(race=attempt_race(self.race), port=port, termination=termination)


def score(result: LapResult, how: str, damage_penalty: float = 0.0) -> float:
    """The trial's score (lower is better): the best or the first lap, plus ``damage_penalty`` s per point of
    the race's damage; an attempt without a lap scores ``FAILURE - metres driven / 100``."""
    if not result.laps:
        return FAILURE - result.distance / 100.0
    return (min(result.laps) if how == "best" else result.laps[0]) + damage_penalty * result.damage


def trial_score(results: list[LapResult], how: str, damage_penalty: float = 0.0) -> float:
    """A trial's score over its races: :func:`score` for one race; for several, the mean over the tracks of
    the lap's seconds per kilometre (so long and short tracks weigh alike), a failed race counting its
    :func:`score` (``FAILURE - metres / 100``, far above any lap)."""
    if len(results) == 1:
        return score(results[0], how, damage_penalty)
    per_track = [score(r, how, damage_penalty) * 1000.0 / r.track_length if r.laps else score(r, how) for r in results]
    return sum(per_track) / len(per_track)


def teacher_commands(teacher: Teacher, aids: AidsConfig, lane: TorcsLane) -> Callable[[np.ndarray], protocol.Command]:
    """The teacher through ``aids`` as a function of the lane's raw sensor vector (NumPy throughout)."""
    return lane_commands(lambda scr: teacher.act(scr, lane.track_length), aids, TEACHER_FIELDS)


def run_trial(params: TeacherParams, port: int, cond: TrialConditions) -> LapResult:
    """Race the teacher once on ``port`` (synchronous server; deterministic), on ``cond.race``.

    The trial drives a :class:`racer.envs.TorcsLane` (TorcsEnv's core: the same
    race, reward, lap detection and end predicates) with the teacher's and the
    aids' NumPy functions (the ones behind ``Teacher`` and the DrivingAids
    transform) on the parameters' own aids, without TorchRL's per-step
    machinery (``benchmarks/tune_trial.py`` compares the two paths).
    """
    lane = TorcsLane(cond.env_config(port), port, rewards=False)  # scored by its laps: no per-tick reward
    return _race(lane, teacher_commands(Teacher(params), params.aids(), lane), cond.scored_laps)


def _race(lane: TorcsLane, command: Callable[[np.ndarray], protocol.Command], laps: int) -> LapResult:
    """Drive ``laps`` laps on ``lane`` with ``command`` (raw sensor vector to SCR command), then stop TORCS;
    the result carries the track's length."""
    collecting = gc.isenabled()
    gc.disable()  # the ticks allocate no cycles; the collector's passes would only pause the loop
    try:
        result = drive(lane_steps(lane, command), laps=laps)
        result.track_length = lane.track_length
        return result
    finally:
        if collecting:
            gc.enable()
        lane.close()


def teacher_trial(params: TeacherParams, port: int, cond: TrialConditions) -> list[LapResult]:
    """:func:`run_trial` on each of the trial's races."""
    return [run_trial(params, port, replace(cond, race=race, tracks=(), cars=())) for race in cond.races()]


def planner_trial(params, port: int, cond: TrialConditions) -> list[LapResult]:
    """The planning teacher (:class:`racer.teacher.planner.Planner` with ``params``) once on each of the
    trial's races, each on its track's model (:func:`racer.warmup.track_model`: cached, or a warm-up lap
    first), after ``cond.practice`` practice laps."""
    from racer.teacher.planner import FIELDS, Planner
    from racer.teacher.practice import practise
    from racer.warmup import track_and_car

    results = []
    for race in cond.races():
        model, car, _ = track_and_car(race, port, cond.track_cache)
        planner = Planner(model, car, params)
        one = replace(cond, race=race, tracks=(), cars=())
        practise(planner, race, port, cond.practice, max_slide=cond.practice_slide)
        lane = TorcsLane(one.env_config(port), port, rewards=False)
        result = _race(lane, lane_commands(planner.act, planner.aids, FIELDS), one.scored_laps)
        result.track_length = model.length  # measured on the warm-up: a standard server reports none
        results.append(result)
    return results


@dataclass(frozen=True)
class Search:
    """What ``racer.tune`` searches: a controller's parameter space (name -> (default, low, high)), its
    parameters from and to a flat ``name -> value`` dict (and from such a JSON file), its default point, and
    its trial (one :class:`LapResult` per race of the conditions)."""

    space: dict[str, tuple[float, float, float]]
    from_flat: Callable[[dict[str, float]], Any]
    to_flat: Callable[[Any], dict[str, float]]
    load: Callable[[str], Any]
    default: Callable[[], Any]
    trial: Callable[[Any, int, TrialConditions], list[LapResult]]


def searches() -> dict[str, Search]:
    """The controllers ``racer.tune controller=NAME`` searches: ``teacher`` and ``planner``."""
    from racer.teacher import SPACE
    from racer.teacher.planner import PLANNER_SPACE, PlannerParams

    return {
        "teacher": Search(SPACE, TeacherParams.from_flat, TeacherParams.to_flat, TeacherParams.load, TeacherParams,
                          teacher_trial),  # fmt: skip
        "planner": Search(PLANNER_SPACE, PlannerParams, lambda p: dict(p.values), PlannerParams.load, PlannerParams,
                          planner_trial),  # fmt: skip
    }
