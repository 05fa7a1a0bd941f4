"""One teacher trial: a headless race of the teacher with given parameters, and its score.

A trial drives ``laps`` laps from a standing start through the usual transform
stack (the aids built from the parameters' own aids knobs) and is scored by
its best clean lap or by its standing-start lap. A car that leaves the track,
spins, crashes or stops making progress ends the race there (TorcsEnv's
predicates; the stuck detector is the no-progress bail-out): the lap it was on
fails and the laps completed before it still count. A trial without a clean
(first) lap is a *failure*: it scores ``FAILURE - metres driven / 100``, so the
search still prefers attempts that got further, and it never crashes the study.
"""

from __future__ import annotations

from dataclasses import dataclass

from torchrl.envs import TransformedEnv

from racer.envs import EndReason, RaceConfig, TerminationConfig, TorcsEnv
from racer.teacher import Teacher, TeacherParams
from racer.transforms import DrivingAids

FAILURE = 1000.0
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
    """Race the teacher once on ``port`` (synchronous server; deterministic)."""
    race = RaceConfig(
        track=cond.track, category=cond.category, car=cond.car, laps=cond.laps + 1, races=1,
        fuel_factor=cond.fuel_factor, damage_factor=cond.damage_factor,
    )  # fmt: skip
    # the race itself is the time limit: the env's 180 s truncation would cut a 3-lap race
    ending = TerminationConfig(max_ticks=cond.max_ticks)
    # the teacher reads raw fields: of the stack it needs only the aids (the same ones as every path)
    env = TransformedEnv(TorcsEnv(port=port, race=race, termination=ending), DrivingAids(params.aids()))
    teacher = Teacher(params)
    laps: list[float] = []
    failure, distance = None, 0.0
    try:
        td = env.reset()
        for _ in range(cond.max_ticks):
            td = env.step(teacher(td))
            nxt = td["next"]
            distance = nxt["scr", "distRaced"].item()
            lap = nxt["lap_time"].item()
            if lap > 0:
                laps.append(lap)
                if len(laps) >= (1 if cond.score == "first" else cond.laps):
                    break
            if (nxt["scr", "trackPos"].abs() > 1).item():
                failure = "off track"  # a clean lap never leaves the track
                break
            if nxt["done"].item():
                failure = EndReason(nxt["end_reason"].item()).name
                break
            td = nxt  # the next step starts from this observation (cheaper than step_mdp here)
        else:
            failure = "tick limit"
    finally:
        env.close()
    return TrialResult(laps, failure, distance)
