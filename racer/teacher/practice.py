"""Practice laps: the planner drives its plan in fresh races before the scored one and slows the corners where it
ran wide, as the SCR championship's warm-up stage allowed.

    result = practise(planner, race, port, laps=4)     # race: the scored race's RaceConfig

Each practice lap is the standing-start lap of a fresh synchronous race of
``race``'s track, car and conditions, ended by the env's predicates at the
scored trial's limits (:data:`MAX_TICKS`) except that the car may run off
the track for up to :data:`OFF_TRACK_TICKS` ticks and go on, so one lap shows
every spot rather than only the first. A *spot* is where the car strayed more than ``max_error`` m
from the planned line (once it has raced :data:`LAUNCH` m from its grid slot), came within ``1 - edge`` of the half-width of an edge
(``|trackPos| > edge``), slid (with ``max_slide`` > 0 deg: a slip angle
``|atan2(speedY, speedX)|`` beyond it, after :data:`LAUNCH` m too), took damage, or the race ended short of the lap (off
the track); runs of troubled ticks count once, at their first tick. After a lap with spots, :meth:`racer.teacher.planner.Planner.slow_down`
lowers the cornering limit around each and the speeds are planned again;
practice stops at the first lap without spots or after ``laps`` laps, and the
planner keeps the plan of the best lap: of the complete laps that never left
the track, the one with the least damage and then the fastest; without one,
the last (slowest) plan. Laps are deterministic on a synchronous server, so the
scored race then drives that lap again. ``command`` practises the line of a
high-level command instead (:meth:`racer.teacher.planner.Planner.line`), each
line with a scale of its own; :func:`practise_commands` practises every banded one.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from racer.envs import RaceConfig, TerminationConfig, TorcsEnvConfig
from racer import protocol
from racer.envs.torcs_lane import TorcsLane
from racer.laps import LapResult, Step, attempt_race, drive, lane_commands, lane_steps
from racer.teacher.planner import FIELDS, Planner
from racer.transforms.command import BANDS

__all__ = ["Practice", "check_practice_slide", "practise", "practise_commands", "trouble_spots"]

_S, _POS, _RACED, _VX, _VY = (protocol.SENSOR_SLICES[name].start
                              for name in ("distFromStart", "trackPos", "distRaced", "speedX", "speedY"))
LAUNCH = 100.0  # m raced before the line error counts: the grid slot is off the line
OFF_TRACK_TICKS = 150  # ticks (3 s) a practice lap may spend off the track before it ends
MAX_TICKS = 20_000  # ticks a practice lap may last (racer.tune's trial limit)


@dataclass
class Practice:
    """What practice did: each lap's result and spots (m along the lap), the lap whose plan was kept (index;
    None: no lap stayed on the track, the last plan is kept), and its wall time (s)."""

    laps: list[LapResult] = field(default_factory=list)
    spots: list[list[float]] = field(default_factory=list)
    kept: int | None = None
    wall_s: float = 0.0

    def lap_list(self) -> str:
        """Each lap's time (s) or outcome, comma-separated, for a progress line."""
        return ", ".join(f"{r.first_lap:.3f} s" if r.first_lap else r.outcome for r in self.laps)

    def summary(self) -> dict:
        """For a run's summary: laps, their spots and outcomes, the wall time."""
        return {"laps": len(self.laps), "outcomes": [r.outcome for r in self.laps], "lap_times": [r.first_lap for r in self.laps],
                "spots": [[round(s, 1) for s in spots] for spots in self.spots], "kept": self.kept,
                "wall_s": round(self.wall_s, 2)}  # fmt: skip


def check_practice_slide(value: float, name: str = "practice_slide") -> float:
    """``value`` (deg of slip angle that counts as trouble; 0: off), refused by ``name`` when negative."""
    if value < 0:
        raise ValueError(f"{name}={value}: give the slip angle (deg) beyond which practice slows the plan, or 0 to "
                         "leave slides alone")  # fmt: skip
    return value


def trouble_spots(dist_from_start: np.ndarray, track_pos: np.ndarray, error: np.ndarray, damage: np.ndarray,
                  complete: bool, edge: float = 0.9, max_error: float = 1.5, slide: np.ndarray | None = None,
                  max_slide: float = 0.0) -> tuple[list[float], list[float]]:  # fmt: skip
    """m along the lap where trouble began (see the module docstring), from one lap's ticks (``error``: m
    from the planned line; ``slide``: deg of slip angle, counted beyond ``max_slide`` when that is > 0): (the
    spots where the car left the track, took damage or stopped short; the spots where it only strayed or slid)."""
    hard = np.abs(track_pos) > 1.0
    hard[1:] |= np.diff(damage) > 0
    if not complete and len(hard):
        hard[-1] = True
    soft = (np.abs(track_pos) > edge) | (np.abs(error) > max_error)
    if max_slide > 0 and slide is not None:
        soft |= np.abs(slide) > max_slide
    return _starts(dist_from_start, hard), _starts(dist_from_start, soft & ~hard)


def _starts(dist_from_start: np.ndarray, hit: np.ndarray) -> list[float]:
    """distFromStart at the first tick of each run of ``hit``."""
    starts = np.flatnonzero(hit & ~np.concatenate([[False], hit[:-1]]))
    return [float(dist_from_start[i]) for i in starts]


def practise(planner: Planner, race: RaceConfig, port: int, laps: int, edge: float = 0.9,
             max_error: float = 1.5, factor: float = 0.9, hard_factor: float = 0.8, max_slide: float = 0.0,
             command: str = "follow_line") -> Practice:  # fmt: skip
    """Up to ``laps`` practice laps of ``planner``, each a fresh race of ``race`` on ``port`` (its car alone on
    the track: :meth:`racer.envs.RaceConfig.alone`), slowing the
    planner down around each lap's spots (:meth:`Planner.slow_down`: ``hard_factor`` on v^2 where the car left
    the track, took damage or stopped, ``factor`` where it strayed or, with ``max_slide`` > 0, slid more than
    that many degrees). ``command``: the high-level command held the whole lap, whose line is practised
    (:meth:`Planner.line`; follow_line: the racing line)."""
    check_practice_slide(max_slide)
    lenient = TerminationConfig(off_track_pos=1.0, off_track_ticks=OFF_TRACK_TICKS, max_ticks=MAX_TICKS)
    config = TorcsEnvConfig(race=attempt_race(replace(race.alone(), laps=1)), port=port, termination=lenient)
    out = Practice()
    t0 = time.perf_counter()
    best: tuple | None = None  # (rank, scale, index) of the best lap so far
    for _ in range(laps):
        ticks: list[tuple[float, float, float, float, float]] = []

        def record(step: Step) -> None:
            flat = step.data.obs
            s, pos = float(flat[_S]), float(flat[_POS])
            launched = flat[_RACED] > LAUNCH
            error = planner.line_error(s, pos, command) if launched else 0.0
            slide = 0.0
            if launched and max_slide:  # only read when slides count
                slide = math.degrees(math.atan2(float(flat[_VY]), max(float(flat[_VX]), 1e-3)))
            ticks.append((s, pos, error, step.damage, slide))

        lane = TorcsLane(config, port, rewards=False)
        try:
            act = functools.partial(planner.act, command=command)
            result = drive(lane_steps(lane, lane_commands(act, planner.aids, FIELDS)), laps=1, on_tick=record)
        finally:
            lane.close()
        s, pos, error, damage, slide = (np.asarray(c) for c in zip(*ticks)) if ticks else (np.empty(0),) * 5
        hard, soft = trouble_spots(s, pos, error, damage, result.complete, edge, max_error, slide, max_slide)
        out.laps.append(result)
        out.spots.append(sorted(hard + soft))
        off = bool(len(pos)) and float(np.abs(pos).max()) > 1.0
        rank = (not result.complete, off, result.damage, result.first_lap or 0.0)
        if best is None or rank < best[0]:
            best = (rank, planner.line(command).scale.copy(), len(out.laps) - 1)
        if not hard and not soft:
            break
        planner.slow_down(hard, hard_factor, command=command)
        planner.slow_down(soft, factor, command=command)
    if best is not None and not best[0][0] and not best[0][1]:  # a lap on the track: drive its plan again
        planner.set_scale(best[1], command)
        out.kept = best[2]
    out.wall_s = time.perf_counter() - t0
    return out


def practise_commands(planner: Planner, race: RaceConfig, port: int, laps: int, max_slide: float = 0.0,
                      echo=print) -> dict[str, Practice]:  # fmt: skip
    """:func:`practise` the line of each banded high-level command the planner executes (keep_left,
    keep_right of its ``command_names``: the command held for the whole lap), up to ``laps`` laps each, so each
    line's speeds are slowed where it ran wide; ``echo`` gets one line per command. Returns each command's
    :class:`Practice` (none for the traffic commands, which drive the racing line)."""
    out = {}
    for command in planner.command_names:
        if command not in BANDS or command == "follow_line":
            continue
        done = out[command] = practise(planner, race, port, laps, max_slide=max_slide, command=command)
        echo(f"practice of {command}: {len(done.laps)} lap(s) in {done.wall_s:.1f} s ({done.lap_list()})")
    return out
