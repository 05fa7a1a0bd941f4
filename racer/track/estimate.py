"""Track geometry from what an SCR client receives: curvature and width under the car, tick by tick.

Frames (all in metres): the car frame has x forward and y to the left; the
track frame at the car's foot point on the track axis has u along the axis
tangent and v to its left. The SCR fields give the car's pose in the track
frame: ``angle`` (rad) is the tangent's heading minus the car's yaw, so a
car-frame vector turns by ``angle`` into the track frame, and the car sits at
``v = trackPos * width / 2``. A range finder at SCR angle beta (degrees,
negative to the left) points along ``(cos beta, -sin beta)`` in the car frame.

If the axis is an arc of curvature kappa (1/m, positive to the left) around
the reach of the beams, each track edge is a concentric arc at lateral offset
``e`` (``+width/2`` the left edge, ``-width/2`` the right), and a beam's hit
point ``(u, v)`` on it satisfies ``u^2 + (v - 1/kappa)^2 = (1/kappa - e)^2``,
that is ``kappa = 2 (v - e) / (u^2 + v^2 - e^2)``: every beam gives a
curvature for either edge. :func:`tick_curvature` keeps the value most beams
agree on (a consensus over both edge hypotheses of every beam), so no beam
needs to be told which edge it hit.
"""

from __future__ import annotations

import math

import numpy as np

from racer.protocol import DEFAULT_ANGLES

__all__ = ["beam_points", "tick_curvature", "tick_width"]

_BEAMS = np.radians(np.asarray(DEFAULT_ANGLES, dtype=np.float64))
_SIDE = (0, 18)  # the -90 and +90 degree beams (left, right)
MAX_RANGE = 200.0  # m, a range finder's reach: a reading there saw no edge


def beam_points(track: np.ndarray, angle: float, pos_v: float, beams: np.ndarray = _BEAMS) -> tuple[np.ndarray, np.ndarray]:
    """The range finders' hit points ``(u, v)`` in the track frame (m), NaN where a beam saw no edge.

    Args:
        track: the 19 ``track`` readings, m.
        angle: the ``angle`` field, rad.
        pos_v: the car's lateral offset from the axis, m (``trackPos * width / 2``).
        beams: the range finders' angles, rad (SCR convention: negative to the left).
    """
    r = np.where((track > 0) & (track < MAX_RANGE - 1e-3), track, np.nan)
    x, y = r * np.cos(beams), -r * np.sin(beams)
    c, s = math.cos(angle), math.sin(angle)
    return x * c - y * s, x * s + y * c + pos_v


def tick_width(track: np.ndarray, angle: float, track_pos: float) -> float:
    """Track width (m) from the two side beams, NaN when the car is off the track, too close to an edge to tell
    or turned too far from the axis.

    The left beam reaches the left edge at ``(1 - trackPos) * width / 2`` across the axis, the right one the right
    edge at ``(1 + trackPos) * width / 2`` (on a straight; the side beams are short, so a bend changes little);
    the two give ``width`` twice, and their mean is returned.
    """
    if abs(track_pos) >= 0.9 or abs(angle) > 0.5:
        return math.nan
    left, right = track[_SIDE[0]], track[_SIDE[1]]
    if not (0 < left < MAX_RANGE and 0 < right < MAX_RANGE):
        return math.nan
    across = math.cos(angle)
    return float((2 * left * across / (1 - track_pos) + 2 * right * across / (1 + track_pos)) / 2)


def tick_curvature(
    u: np.ndarray, v: np.ndarray, width: float, *, min_reach: float = 8.0, max_reach: float = 30.0, tolerance: float = 6e-4
) -> tuple[np.ndarray, np.ndarray]:
    """The hit points that agree on one axis curvature: each one's curvature (1/m, positive to the left) under
    its edge hypothesis, and its reach (m along the axis); empty arrays when fewer than three agree.

    Only hit points between ``min_reach`` and ``max_reach`` ahead are used: nearer ones carry little curvature,
    farther ones span more than one bend. Each point gives one curvature per edge hypothesis; the consensus is the
    candidate with the most points (either hypothesis) within ``tolerance``; each agreeing point keeps the
    hypothesis nearer to it. Where the curvature varies, a point's value describes the axis between the car and
    it (:func:`racer.track.model.fit_track_model` places it part of the way).
    """
    none = (np.empty(0), np.empty(0))
    ok = np.isfinite(u) & (u > min_reach) & (u < max_reach)
    if ok.sum() < 3 or not math.isfinite(width):
        return none
    u, v = u[ok], v[ok]
    half = width / 2
    radial = u * u + v * v - half * half
    kappa = np.stack([2 * (v - half) / radial, 2 * (v + half) / radial])  # (2, n): left edge, right edge
    candidates = kappa.ravel()
    near = np.abs(kappa[None, :, :] - candidates[:, None, None]) < tolerance  # (2n, 2, n)
    agree = near.any(axis=1)  # (2n, n): point j agrees with candidate i under one of its hypotheses
    best = int(agree.sum(axis=1).argmax())
    members = agree[best]
    if members.sum() < 3:
        return none
    c = candidates[best]
    chosen = np.where(np.abs(kappa[0] - c) <= np.abs(kappa[1] - c), kappa[0], kappa[1])
    return chosen[members], u[members]
