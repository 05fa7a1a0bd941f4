"""Track and car models kept per track and car: loaded when present and sound, built by a warm-up lap otherwise.

    model, warmup = track_model(race, port=3001)   # warmup: None when the cached model served
    model, car, warmup = track_and_car(race, port=3001)   # and the car's (race.car as it drives race.track)

Models live in ``~/.cache/racer/tracks/`` (or ``cache=``): the track's in
``CATEGORY-NAME.CAR.json``, the car's beside it in ``CATEGORY-NAME.CAR.car.json``
(what a car holds can depend on the surface); a warm-up at another speed cap
than the default 120 km/h (``planner.warmup_speed``) keeps its own pair,
``CATEGORY-NAME.CAR@80kmh.json``, since a model depends on how its lap was driven. One warm-up lap builds both,
and each car its own: a warm-up is driven in the car's own way, and a track's
model, fitted to the beams of one car's lap, differs a little from another's,
so that a car's laps never depend on which car warmed up first. A
cached model is used when it loads cleanly; a damaged one, or
``rebuild=True``, runs the warm-up lap again and replaces both. When the server
reports the track's length (racer's robot does), a new model's measured
length must agree with it within a metre. A warm-up lap that does not complete
is driven again slower (:func:`racer.warmup.lap.warmup_with_retries`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from racer.envs import RaceConfig, TerminationConfig, TorcsEnvConfig
from racer.envs.torcs_lane import TorcsLane
from racer.laps import attempt_race
from racer.track.car import CarModel, fit_car_model
from racer.track.model import TrackModel, fit_track_model
from racer.warmup.lap import WarmupFailed, drive_warmup, warmup_with_retries

__all__ = ["Warmup", "car_path", "model_path", "track_and_car", "track_model"]


@dataclass
class Warmup:
    """What building a model cost: the warm-up lap's ticks and wall time, the fit's wall time (s)."""

    ticks: int
    drive_s: float
    fit_s: float
    path: Path


WARMUP_SPEED = 120.0  # km/h: the warm-up's default speed cap


def model_path(race: RaceConfig, cache: str | Path | None = None, speed_cap: float = WARMUP_SPEED) -> Path:
    """The track's model as ``race.car``'s warm-up at ``speed_cap`` km/h built it (another cap than the default
    is part of the name: ``CATEGORY-TRACK.CAR@80kmh.json``)."""
    folder = Path(cache).expanduser() if cache else Path.home() / ".cache" / "racer" / "tracks"
    cap = "" if speed_cap == WARMUP_SPEED else f"@{speed_cap:g}kmh"
    return folder / f"{race.category}-{race.track}.{race.car}{cap}.json"


def car_path(race: RaceConfig, cache: str | Path | None = None, speed_cap: float = WARMUP_SPEED) -> Path:
    """The car's model beside the track's."""
    return model_path(race, cache, speed_cap).with_suffix(".car.json")


def track_model(
    race: RaceConfig, port: int, cache: str | Path | None = None, speed_cap: float = WARMUP_SPEED, rebuild: bool = False
) -> tuple[TrackModel, Warmup | None]:
    """The model of ``race``'s track and, when one had to be built, its :class:`Warmup` (else None).

    The warm-up lap races a fresh one-lap race of the same track and car on ``port`` (synchronous), before and
    apart from any scored race; it builds the car's model too."""
    cached = None if rebuild else _load(TrackModel, model_path(race, cache, speed_cap))
    if cached is not None:
        return cached, None
    model, _, warmup = _warm_up(race, port, cache, speed_cap)
    return model, warmup


def track_and_car(
    race: RaceConfig, port: int, cache: str | Path | None = None, speed_cap: float = WARMUP_SPEED, rebuild: bool = False
) -> tuple[TrackModel, CarModel, Warmup | None]:
    """The models of ``race``'s track and of ``race.car`` as it drives there and, when they had to be built, the
    :class:`Warmup` (else None): a warm-up lap builds both when either is missing."""
    track = None if rebuild else _load(TrackModel, model_path(race, cache, speed_cap))
    car = None if rebuild else _load(CarModel, car_path(race, cache, speed_cap))
    if track is not None and car is not None:
        return track, car, None
    return _warm_up(race, port, cache, speed_cap)


def _load(kind, path: Path):
    if not path.is_file():
        return None
    try:
        return kind.load(path)
    except ValueError as e:
        print(f"warning: {e}; building the model again")
        return None


def _warm_up(race: RaceConfig, port: int, cache: str | Path | None, speed_cap: float) -> tuple[TrackModel, CarModel, Warmup]:
    """Drive the warm-up lap (slower after a failed one) and save the track's and the car's model."""
    env = TorcsEnvConfig(
        race=attempt_race(RaceConfig(track=race.track, category=race.category, car=race.car, laps=1)), port=port,
        termination=TerminationConfig(max_ticks=0),
    )  # fmt: skip
    lane = TorcsLane(env, port)
    t0 = time.perf_counter()
    try:
        track_log, car_log = warmup_with_retries(lambda cap: drive_warmup(lane, speed_cap=cap), race.track, speed_cap)
        reported = lane.track_length
    finally:
        lane.close()
    t1 = time.perf_counter()
    model = fit_track_model(track_log, name=f"{race.category}/{race.track}")
    if reported is not None and abs(model.length - reported) > 1.0:
        raise WarmupFailed(
            f"{race.track}: the warm-up lap measured {model.length:.1f} m but the server reports a {reported:.1f} m "
            "track: the lap was not driven through (the car cut the course, or distFromStart jumped). Drive the "
            "warm-up again at another speed cap (planner.warmup_speed, km/h)"
        )
    try:
        car = fit_car_model(car_log, race.car)
    except ValueError as e:
        raise WarmupFailed(
            f"{race.track}: {e}. Drive the warm-up again at another speed cap (planner.warmup_speed, km/h)"
        ) from None
    path = model_path(race, cache, speed_cap)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    car.save(car_path(race, cache, speed_cap))
    return model, car, Warmup(ticks=len(track_log.angle), drive_s=t1 - t0, fit_s=time.perf_counter() - t1, path=path)
