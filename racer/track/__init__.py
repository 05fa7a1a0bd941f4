"""A track model from an SCR client's sensors, and plans on it (the planning teacher's ground).

    from racer.track import TrackModel, track_model
    model, warmup = track_model(RaceConfig(track="wheel-1"), port=3001)   # cached, or a warm-up lap first
    model, car, warmup = track_and_car(RaceConfig(track="wheel-1", car="p406"), port=3001)

- :mod:`racer.track.estimate`: curvature and width under the car from the range finders, tick by tick;
- :mod:`racer.track.model`: :class:`TrackModel` (curvature and width along ``distFromStart``) and its fit;
- :mod:`racer.track.car`: :class:`CarModel` (gear ratios, rev limit, wheels) and its fit, and the warm-up's
  gearbox that finds them;
- :mod:`racer.track.warmup`: the warm-up lap that logs the readings (driven again slower when it fails);
- :mod:`racer.track.cache`: models per track and car, built once;
- :mod:`racer.track.plan`: the minimum-curvature racing line and the speed profile.
"""

from racer.track.cache import track_and_car, track_model
from racer.track.car import CarModel, fit_car_model
from racer.track.model import TrackModel, WarmupLog, fit_track_model
from racer.track.plan import CarLimits, racing_line, speed_profile

__all__ = [
    "CarLimits", "CarModel", "TrackModel", "WarmupLog", "fit_car_model", "fit_track_model", "racing_line",
    "speed_profile", "track_and_car", "track_model",
]  # fmt: skip
