"""A track model from an SCR client's sensors, a car model, and plans on them (the planning teacher's ground).

    from racer.track import TrackModel, fit_track_model, racing_line
    model = fit_track_model(warmup_log, name="road/wheel-1")     # a WarmupLog: one lap's readings

NumPy and SciPy only: the warm-up lap that records the readings, and the cache of the models it builds, are
:mod:`racer.warmup` (it drives TORCS).

- :mod:`racer.track.estimate`: curvature and width under the car from the range finders, tick by tick;
- :mod:`racer.track.model`: :class:`TrackModel` (curvature and width along ``distFromStart``) and its fit;
- :mod:`racer.track.car`: :class:`CarModel` (gear ratios, rev limit, wheels, grip) and its fit, and the
  warm-up's gearbox, brake test and weave that let it be read;
- :mod:`racer.track.plan`: the minimum-curvature racing line and the speed profile.
"""

from racer.track.car import CarLog, CarModel, fit_car_model
from racer.track.model import TrackModel, WarmupLog, fit_track_model
from racer.track.plan import CarLimits, racing_line, speed_profile

__all__ = [
    "CarLimits", "CarLog", "CarModel", "TrackModel", "WarmupLog", "fit_car_model", "fit_track_model", "racing_line",
    "speed_profile",
]  # fmt: skip
