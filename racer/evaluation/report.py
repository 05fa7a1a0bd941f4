"""Plots and the per-corner table of one lap's telemetry.

Distances are metres along the lap (``distRaced`` since the lap's first tick);
speeds km/h; times s. With a :class:`racer.track.TrackModel` the corners are
the track's own (:func:`model_corners`: stretches of the axis tighter than
``max_radius`` m), the same for every policy on that track; without one they
are found from the lap itself: stretches where the smoothed steering command
exceeds ``steer_threshold``. Either way spans closer than ``merge_gap`` m merge
and shorter than ``min_length`` m are dropped.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from racer.atomic import atomic_path


@dataclass
class Corner:
    """One corner of a lap; ``delta`` is the time difference to the reference lap (s, positive = slower)."""

    index: int
    start: float
    end: float
    entry_speed: float
    min_speed: float
    exit_speed: float
    time: float
    delta: float | None = None
    radius: float | None = None  # m, the model's tightest radius in the corner (with a track model)


def lap_distance(rows: list[dict]) -> list[float]:
    d0 = rows[0]["distRaced"]
    return [r["distRaced"] - d0 for r in rows]


def _time_at(dist: list[float], times: list[float], d: float) -> float:
    """Lap clock at distance ``d``, linearly interpolated."""
    i = min(max(bisect.bisect_left(dist, d), 1), len(dist) - 1)
    d_a, d_b = dist[i - 1], dist[i]
    w = 0.0 if d_b == d_a else (d - d_a) / (d_b - d_a)
    return times[i - 1] + w * (times[i] - times[i - 1])


def _spans(dist, hit, merge_gap: float, min_length: float) -> list[list[int]]:
    """Index spans of ``hit`` along increasing ``dist``, merged across gaps up to ``merge_gap`` m, at least
    ``min_length`` m long."""
    spans: list[list[int]] = []
    for i, h in enumerate(hit):
        if not h:
            continue
        if spans and dist[i] - dist[spans[-1][1]] <= merge_gap:
            spans[-1][1] = i
        else:
            spans.append([i, i])
    return [s for s in spans if dist[s[1]] - dist[s[0]] >= min_length]


def model_corners(model, max_radius: float = 150.0, merge_gap: float = 25.0, min_length: float = 15.0):
    """The model's corners as (start m, end m, tightest radius m) along ``distFromStart``."""
    k = np.abs(model.curvature)
    return [(float(model.s[a]), float(model.s[b]), float(1.0 / k[a : b + 1].max()))
            for a, b in _spans(model.s, k > 1.0 / max_radius, merge_gap, min_length)]  # fmt: skip


def find_corners(
    rows: list[dict],
    reference: list[dict] | None = None,
    steer_threshold: float = 0.08,
    merge_gap: float = 25.0,
    min_length: float = 15.0,
    smooth: int = 5,
    model=None,
) -> list[Corner]:
    """The corners of one lap's rows (with ``cmd_steer``, ``speedX``, ``curLapTime``, ``distRaced`` and, with a
    ``model``, ``distFromStart``)."""
    dist = lap_distance(rows)
    radii: list[float | None]
    if model is not None:
        start = rows[0]["distFromStart"]  # the lap's distance at a distFromStart s is (s - start) mod length
        corners = model_corners(model, merge_gap=merge_gap, min_length=min_length)
        spans, radii = [], []
        for a, b, radius in corners:
            da, db = (a - start) % model.length, (b - start) % model.length
            if db < da or db > dist[-1]:
                continue  # across the start line of this lap, or beyond its end
            spans.append([bisect.bisect_left(dist, da), min(bisect.bisect_left(dist, db), len(dist) - 1)])
            radii.append(radius)
    else:
        steer = [abs(r["cmd_steer"]) for r in rows]
        smoothed = [sum(steer[max(0, i - smooth + 1) : i + 1]) / len(steer[max(0, i - smooth + 1) : i + 1])
                    for i in range(len(steer))]  # fmt: skip
        spans = _spans(dist, [x > steer_threshold for x in smoothed], merge_gap, min_length)
        radii = [None] * len(spans)
    times = [r["curLapTime"] for r in rows]
    ref = None
    if reference:
        ref = (lap_distance(reference), [r["curLapTime"] for r in reference])
    out = []
    for n, ((a, b), radius) in enumerate(zip(spans, radii), start=1):
        speeds = [r["speedX"] for r in rows[a : b + 1]]
        c = Corner(n, dist[a], dist[b], speeds[0], min(speeds), speeds[-1], times[b] - times[a], radius=radius)
        if ref is not None:
            c.delta = c.time - (_time_at(*ref, dist[b]) - _time_at(*ref, dist[a]))
        out.append(c)
    return out


def corner_table(corners: list[Corner]) -> str:
    """A fixed-width text table of the corners."""
    head = (f"{'corner':>6} {'from m':>7} {'to m':>7} {'radius':>6} {'entry':>6} {'min':>6} {'exit':>6} {'time s':>7} "
            f"{'vs ref':>7}")  # fmt: skip
    lines = [head]
    for c in corners:
        delta = f"{c.delta:+7.3f}" if c.delta is not None else f"{'-':>7}"
        radius = f"{c.radius:>6.0f}" if c.radius is not None else f"{'-':>6}"
        lines.append(
            f"{c.index:>6} {c.start:>7.0f} {c.end:>7.0f} {radius} {c.entry_speed:>6.1f} {c.min_speed:>6.1f} "
            f"{c.exit_speed:>6.1f} {c.time:>7.3f} {delta}"
        )
    return "\n".join(lines)


def plot_lap(rows: list[dict], out_dir: Path, title: str) -> list[Path]:
    """speed.png (speed against distance) and line.png (steering and lateral position against distance)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dist = lap_distance(rows)
    written = []
    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.plot(dist, [r["speedX"] for r in rows], lw=1)
    ax.set(xlabel="distance along the lap (m)", ylabel="speed (km/h)", title=f"{title}: speed")
    ax.grid(alpha=0.3)
    written.append(save_figure(fig, out_dir / "speed.png"))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    top.plot(dist, [r["cmd_steer"] for r in rows], lw=0.8)
    top.set(ylabel="steer (+ left)", title=f"{title}: steering and lateral position")
    bottom.plot(dist, [r["trackPos"] for r in rows], lw=0.8, color="tab:orange")
    bottom.axhline(1.0, color="grey", lw=0.5)
    bottom.axhline(-1.0, color="grey", lw=0.5)
    bottom.set(xlabel="distance along the lap (m)", ylabel="trackPos (+1 left edge)")
    for a in (top, bottom):
        a.grid(alpha=0.3)
    written.append(save_figure(fig, out_dir / "line.png"))
    return written


def plot_map(rows: list[dict], model, out_dir: Path, title: str, reference: list[dict] | None = None) -> Path:
    """map.png: the lap on the track map of ``model`` (a :class:`racer.track.TrackModel`: the axis and edges
    from its curvature and width), each tick at its ``distFromStart`` and ``trackPos``, coloured by speed;
    beside it the ``reference`` lap when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    laps = [(rows, title)] + ([(reference, "reference")] if reference else [])
    fig, axes = plt.subplots(1, len(laps), figsize=(7 * len(laps), 6.5), squeeze=False)
    x, y = model.centre_line()
    theta = model.step_heading()
    nx, ny = -np.sin(theta), np.cos(theta)
    speeds = [r["speedX"] for lap, _ in laps for r in lap]
    for ax, (lap, name) in zip(axes[0], laps):
        for side in (-1, 1):
            ax.plot(x + side * nx * model.width / 2, y + side * ny * model.width / 2, color="grey", lw=0.6)
        s = np.array([r["distFromStart"] for r in lap]) % model.length
        half = model.width_at(s) / 2 * np.array([r["trackPos"] for r in lap])
        cx, cy = np.interp(s, model.s, x, period=model.length), np.interp(s, model.s, y, period=model.length)
        t = np.interp(s, model.s, np.unwrap(theta), period=model.length)
        points = ax.scatter(cx - np.sin(t) * half, cy + np.cos(t) * half, c=[r["speedX"] for r in lap], s=2,
                            cmap="viridis", vmin=min(speeds), vmax=max(speeds))  # fmt: skip
        ax.set(title=f"{name}: line coloured by speed", aspect="equal", xlabel="x (m)", ylabel="y (m)")
    fig.colorbar(points, ax=axes[0].tolist(), label="speed (km/h)")
    return save_figure(fig, Path(out_dir) / "map.png")


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` as a PNG atomically and close it; returns ``path``."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    return path
