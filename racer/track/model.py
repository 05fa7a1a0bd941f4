"""A model of a circuit built from a warm-up lap's sensor readings: curvature and width along ``distFromStart``.

    model = fit_track_model(log, name="road/corkscrew")   # log: WarmupLog of one lap
    model.curvature_at(s)    # 1/m, positive to the left
    x, y = model.centre_line()
    model.save(path); TrackModel.load(path)

The model is sampled every ``step`` metres of the track axis: sample ``i``
describes ``s = i * step``. Curvature comes from the range finders
(:func:`racer.track.estimate.tick_curvature`: the beams that agree on one
curvature, each placed ``place`` of its reach ahead), binned along the lap, the median of each bin, gaps
filled around the loop and smoothed; the heading it integrates to is then
closed to one full turn (a circuit turns by 2 pi). Width is the median of the
side beams' estimates.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from racer.atomic import write_json
from racer.track.estimate import beam_points, tick_curvature, tick_width

__all__ = ["TrackModel", "WarmupLog", "fit_track_model"]

FORMAT = 1


@dataclass
class WarmupLog:
    """The sensor readings of a warm-up lap, one row a tick (NumPy arrays).

    Attributes:
        dist_from_start: m, ``distFromStart``.
        dist_raced: m, ``distRaced``.
        angle: rad, ``angle``.
        track_pos: ``trackPos``.
        track: m, ``(ticks, 19)`` range finders at the standard angles.
    """

    dist_from_start: np.ndarray
    dist_raced: np.ndarray
    angle: np.ndarray
    track_pos: np.ndarray
    track: np.ndarray

    def lap_length(self) -> float:
        """m, the track's length from where ``distFromStart`` wraps: the distance raced across the wrap plus the
        distance from start just before it, minus just after."""
        jumps = np.flatnonzero(np.diff(self.dist_from_start) < -100.0)
        if len(jumps) == 0:
            raise ValueError("the warm-up log never crosses the start line: drive until distFromStart wraps")
        i = jumps[-1]
        return float(self.dist_from_start[i] + (self.dist_raced[i + 1] - self.dist_raced[i]) - self.dist_from_start[i + 1])


@dataclass
class TrackModel:
    """Curvature (1/m, positive to the left) and width (m) of a circuit every ``step`` m of its axis.

    Attributes:
        name: the track (``category/name``, as in :class:`racer.envs.RaceConfig`).
        length: m, the axis length (one lap).
        step: m between samples.
        curvature: 1/m, ``(n,)``.
        width: m, ``(n,)``.
        coverage: fraction of the samples that had a direct estimate (the rest are interpolated).
    """

    name: str
    length: float
    step: float
    curvature: np.ndarray
    width: np.ndarray
    coverage: float = 1.0

    @property
    def s(self) -> np.ndarray:
        """m, the samples' positions along the axis."""
        return np.arange(len(self.curvature)) * self.step

    def curvature_at(self, s) -> np.ndarray:
        """1/m at ``s`` (m, any shape, taken modulo the length), linearly interpolated around the loop."""
        return _loop_interp(np.asarray(s, dtype=np.float64) % self.length, self.s, self.curvature, self.length)

    def width_at(self, s) -> np.ndarray:
        """m at ``s`` (m, any shape, taken modulo the length)."""
        return _loop_interp(np.asarray(s, dtype=np.float64) % self.length, self.s, self.width, self.length)

    def heading(self) -> np.ndarray:
        """rad, the axis heading at each sample (0 at the start line), integrated from the curvature."""
        return np.concatenate([[0.0], np.cumsum(self.curvature[:-1] * self.step)])

    def step_heading(self) -> np.ndarray:
        """rad, the axis heading halfway through each sample's step: the direction of the step to the next
        sample, and the frame (tangent, left normal) the x-y maps put offsets from the axis in."""
        return self.heading() + self.curvature * self.step / 2

    def centre_line(self) -> tuple[np.ndarray, np.ndarray]:
        """m, the axis's x-y at each sample (start line at the origin, heading along +x), integrated from the
        heading; the small gap where the loop should close is spread along the lap."""
        theta = self.step_heading()
        dx, dy = np.cos(theta) * self.step, np.sin(theta) * self.step
        x, y = np.concatenate([[0.0], np.cumsum(dx)]), np.concatenate([[0.0], np.cumsum(dy)])
        frac = np.linspace(0.0, 1.0, len(x))
        x, y = x - frac * x[-1], y - frac * y[-1]
        return x[:-1], y[:-1]

    # -- files -----------------------------------------------------------------

    def save(self, path: Path) -> Path:
        """Write the model as JSON, atomically; returns the path."""
        write_json(Path(path), {
            "format": FORMAT, "name": self.name, "length": self.length, "step": self.step, "coverage": self.coverage,
            "curvature": self.curvature.tolist(), "width": self.width.tolist(),
        })  # fmt: skip
        return Path(path)

    @classmethod
    def load(cls, path: Path) -> "TrackModel":
        """Read a model :meth:`save` wrote; a damaged or foreign file raises ValueError naming it."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
            model = cls(
                name=str(d["name"]), length=float(d["length"]), step=float(d["step"]), coverage=float(d["coverage"]),
                curvature=np.asarray(d["curvature"], dtype=np.float64), width=np.asarray(d["width"], dtype=np.float64),
            )  # fmt: skip
            fmt = d["format"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path} is not a racer track model ({type(e).__name__}: {e}); delete it to build it again") from None
        n = len(model.curvature)
        if fmt != FORMAT or n == 0 or model.width.shape != (n,) or abs(n * model.step - model.length) > model.step:
            raise ValueError(f"{path} is not a track model of this version (format {fmt}, {n} samples); delete it to build it again")
        if not (np.isfinite(model.curvature).all() and np.isfinite(model.width).all()):
            raise ValueError(f"{path} holds non-finite values; delete it to build it again")
        return model


def fit_track_model(
    log: WarmupLog, name: str, step: float = 2.0, smooth: float = 10.0, min_reach: float = 8.0, max_reach: float = 30.0,
    place: float = 0.6,
) -> TrackModel:
    """The :class:`TrackModel` of one warm-up lap (see the module docstring).

    Args:
        log: the lap's readings; it must cross the start line (for the length) and should cover the whole lap.
        name: the track's name, kept in the model.
        step: m between samples.
        smooth: m, the width of the moving average over the binned curvature.
        min_reach, max_reach: m, the range-finder hits used (see :func:`racer.track.estimate.tick_curvature`).
        place: where along its reach a hit's curvature is placed (0: at the car, 1: at the hit). The defaults
            (30 m, 0.6) gave the closest match to TORCS's own segment lists on the six development tracks.
    """
    length = log.lap_length()
    n = max(int(round(length / step)), 8)
    step = length / n
    kappa_bins: list[list[float]] = [[] for _ in range(n)]
    width_bins: list[list[float]] = [[] for _ in range(n)]
    for i in range(len(log.dist_from_start)):
        track, angle, pos = log.track[i], float(log.angle[i]), float(log.track_pos[i])
        if (track < 0).all():
            continue  # off the track: the range finders read -1
        w = tick_width(track, angle, pos)
        here = int(log.dist_from_start[i] / step) % n
        if math.isfinite(w):
            width_bins[here].append(w)
        width = w if math.isfinite(w) else _latest(width_bins, here)
        if not math.isfinite(width):
            continue
        u, v = beam_points(track, angle, pos * width / 2)
        kappas, reach = tick_curvature(u, v, width, min_reach=min_reach, max_reach=max_reach)
        for k, at in zip(kappas.tolist(), ((log.dist_from_start[i] + reach * place) / step).astype(np.int64) % n):
            kappa_bins[at].append(k)
    kappa, covered = _fill_loop([np.median(b) if b else math.nan for b in kappa_bins])
    if covered == 0:
        raise ValueError("no tick of the warm-up log gave a curvature: was the car on the track with its range finders?")
    width, _ = _fill_loop([np.median(b) if b else math.nan for b in width_bins])
    kappa = _smooth_loop(kappa, max(int(round(smooth / step)), 1))
    turn = kappa.sum() * step  # rad; a circuit turns once, either way round
    kappa = kappa - (turn - math.copysign(2 * math.pi, turn)) / length
    return TrackModel(name=name, length=length, step=step, curvature=kappa, width=width, coverage=covered / n)


def _latest(bins: list[list[float]], i: int) -> float:
    """The most recent width estimate at or before bin ``i`` (NaN if none yet)."""
    for j in range(i, i - len(bins), -1):
        if bins[j % len(bins)]:
            return bins[j % len(bins)][-1]
    return math.nan


def _fill_loop(values: list[float]) -> tuple[np.ndarray, int]:
    """NaN samples filled by linear interpolation around the loop; returns (values, samples that had a value)."""
    a = np.asarray(values, dtype=np.float64)
    ok = np.flatnonzero(np.isfinite(a))
    if len(ok) == 0:
        return np.zeros_like(a), 0
    n = len(a)
    idx = np.arange(n)
    xp = np.concatenate([ok - n, ok, ok + n])
    return np.interp(idx, xp, np.tile(a[ok], 3)), len(ok)


def _smooth_loop(a: np.ndarray, k: int) -> np.ndarray:
    """Centred moving average of ``k`` samples around the loop."""
    if k <= 1:
        return a
    padded = np.concatenate([a[-k:], a, a[:k]])
    kernel = np.ones(k) / k
    return np.convolve(padded, kernel, mode="same")[k:-k]


def _loop_interp(s: np.ndarray, xs: np.ndarray, ys: np.ndarray, length: float) -> np.ndarray:
    return np.interp(s, np.concatenate([xs, [length]]), np.concatenate([ys, ys[:1]]))
