"""Plans on a :class:`racer.track.TrackModel`: a racing line and the speed profile along it.

- :func:`racing_line`: the lateral offset from the axis (m, positive to the
  left) at every sample that minimises the line's summed squared curvature,
  within the track's width less a margin: a bounded linear least-squares
  problem on the second differences of the line's x-y points (an active-set
  iteration over SciPy's sparse solver), scaled toward the centre line by
  ``aggressiveness``;
- :func:`speed_profile`: the fastest speed at every sample of a line that
  keeps the lateral acceleration under the grip (with downforce growing with
  v^2), then a forward pass for the engine's acceleration and a backward
  pass for braking, each with the same grip model.

Units: metres, seconds, m/s; curvature in 1/m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from racer.track.model import TrackModel

__all__ = ["CarLimits", "line_curvature", "racing_line", "speed_profile"]

G = 9.81  # m/s^2


@dataclass(frozen=True)
class CarLimits:
    """The grip and power the speed profile assumes.

    Attributes:
        grip: tyre friction coefficient (lateral and braking acceleration / g at low speed).
        downforce: 1/m; the grip's normal force grows by ``downforce * v^2`` (m/s^2) with speed.
        accel: m/s^2, the engine's acceleration at low speed; it falls linearly to 0 at ``top_speed``.
        top_speed: m/s.
        brake: fraction of the grip usable for braking.
    """

    grip: float = 1.6
    downforce: float = 0.004
    accel: float = 12.0
    top_speed: float = 90.0
    brake: float = 0.9


def racing_line(model: TrackModel, margin: float = 1.5, aggressiveness: float = 1.0,
                band: tuple[float, float] = (-1.0, 1.0)) -> np.ndarray:  # fmt: skip
    """m, the line's offset from the axis at each sample (positive to the left): minimum curvature within
    ``width / 2 - margin`` of the axis and within ``band`` (``trackPos`` (low, high): -1 the right edge, +1 the
    left), pulled towards the middle of those bounds by ``aggressiveness`` (1: none; 0: the middle, the centre
    line for the whole band). Where the bounds leave no room, the line runs at their middle."""
    x, y = model.centre_line()
    theta = model.step_heading()
    nx, ny = -np.sin(theta), np.cos(theta)  # left normals
    n = len(x)
    # second difference D r over the loop: r_{i-1} - 2 r_i + r_{i+1}, r_i = c_i + alpha_i * n_i
    rows = np.repeat(np.arange(n), 3)
    cols = (np.arange(n)[:, None] + np.array([-1, 0, 1])[None, :]).ravel() % n
    coef = np.tile([1.0, -2.0, 1.0], n)
    d = sparse.csr_matrix((coef, (rows, cols)), shape=(n, n))
    a = sparse.vstack([d @ sparse.diags(nx), d @ sparse.diags(ny)]).tocsr()
    b = -np.concatenate([d @ x, d @ y])
    half = np.maximum(model.width / 2 - margin, 0.0)
    low, high = np.maximum(band[0] * model.width / 2, -half), np.minimum(band[1] * model.width / 2, half)
    middle = (low + high) / 2
    low, high = np.minimum(low, middle), np.maximum(high, middle)  # no room: both at the middle
    return middle + aggressiveness * (_bounded_least_squares(a, b, low, high) - middle)


def _bounded_least_squares(a: sparse.csr_matrix, b: np.ndarray, low: np.ndarray, high: np.ndarray,
                           max_rounds: int = 100) -> np.ndarray:
    """``argmin |a x - b|`` with ``low <= x <= high`` by an active-set iteration on the normal equations (sparse,
    banded here): solve for the free variables with the others held at their bounds, hold those that overshoot,
    release held ones whose gradient points inside; ends when neither changes (or after ``max_rounds``,
    clipped)."""
    h = (a.T @ a).tocsc() + sparse.identity(a.shape[1], format="csc") * 1e-9
    g = a.T @ b
    x = np.zeros(a.shape[1])
    held = np.zeros(a.shape[1], dtype=bool)
    for _ in range(max_rounds):
        free = ~held
        rhs = g[free] - h[free][:, held] @ x[held]
        x[free] = spsolve(h[free][:, free], rhs)
        over, under = free & (x > high), free & (x < low)
        if over.any() or under.any():
            x[over], x[under] = high[over], low[under]
            held |= over | under
            continue
        grad = h @ x - g
        release = held & (((x <= low) & (grad < 0)) | ((x >= high) & (grad > 0)))
        if not release.any():
            return x
        held &= ~release
    return np.clip(x, low, high)


def line_curvature(model: TrackModel, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(curvature 1/m, step m) of the line ``offset`` (m from the axis) at each sample: from its x-y points,
    by the turning angle between neighbouring steps."""
    x, y = model.centre_line()
    theta = model.step_heading()
    px, py = x - offset * np.sin(theta), y + offset * np.cos(theta)
    dx, dy = np.roll(px, -1) - px, np.roll(py, -1) - py
    step = np.hypot(dx, dy)
    heading = np.arctan2(dy, dx)
    turn = (heading - np.roll(heading, 1) + math.pi) % (2 * math.pi) - math.pi
    return turn / ((step + np.roll(step, 1)) / 2), step


def speed_profile(curvature: np.ndarray, step: np.ndarray | float, car: CarLimits, scale: np.ndarray | None = None) -> np.ndarray:
    """m/s at each sample of a closed line (``curvature`` 1/m and ``step`` m to the next sample).

    The cornering limit solves ``v^2 |k| = grip (g + downforce v^2)``, times ``scale`` (per sample, on v^2;
    None: 1) where practice found a corner too fast; the forward pass adds
    ``2 a ds`` to v^2 with the engine's ``a`` less what cornering uses of the grip, the backward pass the
    same for braking; each runs twice round the loop so that the start line is no boundary.
    """
    k = np.abs(np.asarray(curvature, dtype=np.float64))
    ds = np.broadcast_to(np.asarray(step, dtype=np.float64), k.shape)
    denom = k - car.grip * car.downforce
    v2 = np.where(denom > 1e-9, car.grip * G / np.maximum(denom, 1e-9), car.top_speed**2)
    if scale is not None:
        v2 = v2 * scale
    v2 = np.minimum(v2, car.top_speed**2)
    n = len(k)

    def grip_left(v2_i: float, i: int, share: float) -> float:
        """m/s^2 of the grip (scaled by ``share``) left after cornering at v^2 on sample i."""
        total = share * car.grip * (G + car.downforce * v2_i)
        lateral = v2_i * k[i]
        return math.sqrt(max(total * total - lateral * lateral, 0.0))

    for _ in range(2):
        for j in range(n):  # forward: acceleration
            i, nxt = j, (j + 1) % n
            v = math.sqrt(v2[i])
            engine = car.accel * max(1.0 - v / car.top_speed, 0.0)
            a = min(engine, grip_left(v2[i], i, 1.0))
            v2[nxt] = min(v2[nxt], v2[i] + 2 * a * ds[i])
    for _ in range(2):
        for j in range(n - 1, -1, -1):  # backward: braking
            i, prev = j, (j - 1) % n
            a = grip_left(v2[i], i, car.brake)
            v2[prev] = min(v2[prev], v2[i] + 2 * a * ds[prev])
    return np.sqrt(v2)
