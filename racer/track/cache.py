"""Track models kept per track: loaded when present and sound, built by a warm-up lap otherwise.

    model, warmup = track_model(race, port=3001)   # warmup: None when the cached model served

Models live in ``~/.cache/racer/tracks/CATEGORY-NAME.json`` (or ``cache=``).
A cached model is used when it loads cleanly; a damaged one, or
``rebuild=True``, runs the warm-up lap again and replaces it. When the server
reports the track's length (racer's robot does), a new model's measured
length must agree with it within a metre.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from racer.envs import RaceConfig, TerminationConfig, TorcsEnvConfig
from racer.envs.torcs_lane import TorcsLane
from racer.evaluation.laps import attempt_race
from racer.track.model import TrackModel, fit_track_model
from racer.track.warmup import drive_warmup

__all__ = ["Warmup", "model_path", "track_model"]


@dataclass
class Warmup:
    """What building a model cost: the warm-up lap's ticks and wall time, the fit's wall time (s)."""

    ticks: int
    drive_s: float
    fit_s: float
    path: Path


def model_path(race: RaceConfig, cache: str | Path | None = None) -> Path:
    folder = Path(cache).expanduser() if cache else Path.home() / ".cache" / "racer" / "tracks"
    return folder / f"{race.category}-{race.track}.json"


def track_model(
    race: RaceConfig, port: int, cache: str | Path | None = None, speed_cap: float = 120.0, rebuild: bool = False
) -> tuple[TrackModel, Warmup | None]:
    """The model of ``race``'s track and, when one had to be built, its :class:`Warmup` (else None).

    The warm-up lap races a fresh one-lap race of the same track and car on ``port`` (synchronous), before and
    apart from any scored race."""
    path = model_path(race, cache)
    if path.is_file() and not rebuild:
        try:
            return TrackModel.load(path), None
        except ValueError as e:
            print(f"warning: {e}; building the model again")
    env = TorcsEnvConfig(
        race=attempt_race(RaceConfig(track=race.track, category=race.category, car=race.car, laps=1)), port=port,
        termination=TerminationConfig(max_ticks=0),
    )  # fmt: skip
    lane = TorcsLane(env, port)
    t0 = time.perf_counter()
    try:
        log = drive_warmup(lane, speed_cap=speed_cap)
        reported = lane.track_length
    finally:
        lane.close()
    t1 = time.perf_counter()
    model = fit_track_model(log, name=f"{race.category}/{race.track}")
    if reported is not None and abs(model.length - reported) > 1.0:
        raise RuntimeError(
            f"the warm-up lap measured {model.length:.1f} m but the server reports a {reported:.1f} m track; "
            "the lap was not driven through (distFromStart jumped?)"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    return model, Warmup(ticks=len(log.angle), drive_s=t1 - t0, fit_s=time.perf_counter() - t1, path=path)
