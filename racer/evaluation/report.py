"""Plots and the per-corner table of one lap's telemetry.

Distances are metres along the lap (``distRaced`` since the lap's first tick);
speeds km/h; times s. Corners are found from the lap itself: stretches where
the smoothed steering command exceeds ``steer_threshold``, merged across gaps
shorter than ``merge_gap`` m and kept when at least ``min_length`` m long.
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


def lap_distance(rows: list[dict]) -> list[float]:
    d0 = rows[0]["distRaced"]
    return [r["distRaced"] - d0 for r in rows]


def _time_at(dist: list[float], times: list[float], d: float) -> float:
    """Lap clock at distance ``d``, linearly interpolated."""
    i = min(max(bisect.bisect_left(dist, d), 1), len(dist) - 1)
    d_a, d_b = dist[i - 1], dist[i]
    w = 0.0 if d_b == d_a else (d - d_a) / (d_b - d_a)
    return times[i - 1] + w * (times[i] - times[i - 1])


def find_corners(
    rows: list[dict],
    reference: list[dict] | None = None,
    steer_threshold: float = 0.08,
    merge_gap: float = 25.0,
    min_length: float = 15.0,
    smooth: int = 5,
) -> list[Corner]:
    """The corners of one lap's rows (with ``cmd_steer``, ``speedX``, ``curLapTime``, ``distRaced``)."""
    dist = lap_distance(rows)
    steer = [abs(r["cmd_steer"]) for r in rows]
    smoothed = [sum(steer[max(0, i - smooth + 1) : i + 1]) / len(steer[max(0, i - smooth + 1) : i + 1]) for i in range(len(steer))]
    spans: list[list[int]] = []
    for i, s in enumerate(smoothed):
        if s <= steer_threshold:
            continue
        if spans and dist[i] - dist[spans[-1][1]] <= merge_gap:
            spans[-1][1] = i
        else:
            spans.append([i, i])
    spans = [s for s in spans if dist[s[1]] - dist[s[0]] >= min_length]
    times = [r["curLapTime"] for r in rows]
    ref = None
    if reference:
        ref = (lap_distance(reference), [r["curLapTime"] for r in reference])
    out = []
    for n, (a, b) in enumerate(spans, start=1):
        speeds = [r["speedX"] for r in rows[a : b + 1]]
        c = Corner(n, dist[a], dist[b], speeds[0], min(speeds), speeds[-1], times[b] - times[a])
        if ref is not None:
            c.delta = c.time - (_time_at(*ref, dist[b]) - _time_at(*ref, dist[a]))
        out.append(c)
    return out


def corner_table(corners: list[Corner]) -> str:
    """A fixed-width text table of the corners."""
    head = f"{'corner':>6} {'from m':>7} {'to m':>7} {'entry':>6} {'min':>6} {'exit':>6} {'time s':>7} {'vs ref':>7}"
    lines = [head]
    for c in corners:
        delta = f"{c.delta:+7.3f}" if c.delta is not None else f"{'-':>7}"
        lines.append(
            f"{c.index:>6} {c.start:>7.0f} {c.end:>7.0f} {c.entry_speed:>6.1f} {c.min_speed:>6.1f} "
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
    written.append(_save(fig, out_dir / "speed.png"))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    top.plot(dist, [r["cmd_steer"] for r in rows], lw=0.8)
    top.set(ylabel="steer (+ left)", title=f"{title}: steering and lateral position")
    bottom.plot(dist, [r["trackPos"] for r in rows], lw=0.8, color="tab:orange")
    bottom.axhline(1.0, color="grey", lw=0.5)
    bottom.axhline(-1.0, color="grey", lw=0.5)
    bottom.set(xlabel="distance along the lap (m)", ylabel="trackPos (+1 left edge)")
    for a in (top, bottom):
        a.grid(alpha=0.3)
    written.append(_save(fig, out_dir / "line.png"))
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
    return _save(fig, Path(out_dir) / "map.png")


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    return path
