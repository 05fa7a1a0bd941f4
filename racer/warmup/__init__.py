"""The warm-up lap that models a track and a car, and the cache of those models (it drives TORCS).

    from racer.warmup import track_model, track_and_car
    model, warmup = track_model(RaceConfig(track="wheel-1"), port=3001)   # cached, or a warm-up lap first
    model, car, warmup = track_and_car(RaceConfig(track="wheel-1", car="p406"), port=3001)

- :mod:`racer.warmup.lap`: the warm-up lap that logs the readings (driven again slower when it fails,
  :class:`WarmupFailed` when none completes);
- :mod:`racer.warmup.cache`: the models per track and car (:mod:`racer.track`), built once.
"""

from racer.warmup.cache import Warmup, car_path, model_path, track_and_car, track_model
from racer.warmup.lap import WarmupFailed, drive_warmup, warmup_with_retries

__all__ = [
    "Warmup", "WarmupFailed", "car_path", "drive_warmup", "model_path", "track_and_car", "track_model",
    "warmup_with_retries",
]  # fmt: skip
