"""Per-tick telemetry of an evaluation run, per-lap figures, and atomic writers.

One row per tick with every raw SCR field (vector fields as ``track_0`` ..
``track_18``), the policy's action (``action_steer``, ``action_accel_brake``),
the command sent (``cmd_accel`` .. ``cmd_gear``, after the driving aids), the reward terms
(``r_progress`` .. ``r_lap``) and the env's reward (``reward``, their sum). Laps are cut where the SCR lap clock restarts.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from racer.atomic import atomic_path, csv_text
from racer.envs.reward import TERMS
from racer import protocol
from racer.envs.torcs_env import COMMAND_FIELDS
from racer.laps import Step
from racer.keys import ACTION, EXPERT_ACTION, EXPERT_PASS, NEXT, POLICY_PASS, REWARD, REWARD_TERMS, SCR, SENT

FORMATS = ("parquet", "csv")  # what write_rows writes


def check_format(fmt: str) -> None:
    """Refuse a telemetry format :func:`write_rows` cannot write, before any driving."""
    if fmt not in FORMATS:
        raise ValueError(f"telemetry format {fmt!r}: use 'parquet' or 'csv'")


def sensor_columns(name: str) -> list[str]:
    n = protocol.SENSOR_FIELDS[name]
    return [name] if n == 1 else [f"{name}_{i}" for i in range(n)]


SENSOR_COLUMNS = [c for name in protocol.SENSOR_FIELDS for c in sensor_columns(name)]


@dataclass
class LapSummary:
    """Figures of one lap: time (s), top speed (km/h), damage at its end, time off track (s, |trackPos| > 1)."""

    lap: int
    time: float
    top_speed: float
    damage: float
    off_track_time: float
    start_tick: int
    end_tick: int


def tick_row(td) -> dict[str, float]:
    """One car's tick as a row: the raw fields after it, the policy's ``"action"`` (clamped to [-1, 1]), the
    ``"sent"`` command, the reward terms and the reward, and, where the td carries one, the
    ``"expert_action"`` (``expert_steer``, ``expert_accel_brake``: an expert's action on the same state, not
    executed; ``expert_pass``: the side of the pass it has under way there, ``"expert_pass"``, 0 without one),
    and a branched student's own pass decision (``policy_pass``, ``"policy_pass"``: +1 left, -1 right, 0 none).
    ``td`` is one car's step (no batch dimensions) with its ``"next"``."""
    nxt = td.get(NEXT)
    row: dict[str, float] = {}
    scr = nxt.get(SCR)
    for name in protocol.SENSOR_FIELDS:
        row.update(zip(sensor_columns(name), scr.get(name).tolist()))
    row["action_steer"], row["action_accel_brake"] = td.get(ACTION).clamp(-1, 1).tolist()
    expert = td.get(EXPERT_ACTION, None)
    if expert is not None:
        row["expert_steer"], row["expert_accel_brake"] = expert.tolist()
        side = td.get(EXPERT_PASS, None)
        row["expert_pass"] = int(side.item()) if side is not None else 0
    decided = td.get(POLICY_PASS, None)
    if decided is not None:
        row["policy_pass"] = int(decided.item())
    sent = dict(zip(COMMAND_FIELDS, nxt.get(SENT).tolist()))
    sent["gear"] = int(sent["gear"])
    row.update({f"cmd_{k}": v for k, v in sent.items()})
    row.update({f"r_{k}": v for k, v in zip(TERMS, nxt.get(REWARD_TERMS).tolist())})
    row[REWARD] = nxt.get(REWARD).item()
    return row


class TelemetryRecorder:
    """A per-tick hook of :func:`racer.laps.drive` on :func:`~racer.laps.env_steps`:
    one row per tick; :meth:`laps` cuts them into laps from the lap times reported at each lap's end.

    Reads the step's policy ``"action"`` and, from its output, the raw fields, the
    ``"sent"`` command, the ``"reward_terms"``, the ``"reward"`` and ``"lap_time"``:
    each value as the env computed it, nothing recomputed.
    """

    def __init__(self) -> None:
        self.rows: list[dict[str, float]] = []
        self.lap_ends: list[tuple[int, float]] = []  # (row index, lap time)

    def __call__(self, step: Step) -> None:
        self.rows.append({"tick": len(self.rows), **tick_row(step.data)})
        if step.lap_time > 0:
            self.lap_ends.append((len(self.rows) - 1, step.lap_time))

    def laps(self) -> list[LapSummary]:
        out, start = [], 0
        for n, (end, time) in enumerate(self.lap_ends, start=1):
            rows = self.rows[start : end + 1]
            out.append(
                LapSummary(
                    lap=n,
                    time=time,
                    top_speed=max(r["speedX"] for r in rows),
                    damage=rows[-1]["damage"],
                    off_track_time=sum(abs(r["trackPos"]) > 1.0 for r in rows) * protocol.TICK_SECONDS,
                    start_tick=start,
                    end_tick=end,
                )
            )
            start = end + 1
        return out

    def lap_rows(self, lap: LapSummary) -> list[dict[str, float]]:
        return self.rows[lap.start_tick : lap.end_tick + 1]


def write_rows(path: Path, rows: list[dict[str, float]]) -> Path:
    """Write rows as Parquet (``.parquet``, through pyarrow) or CSV (``.csv``); returns ``path``."""
    if not rows:
        raise ValueError(f"no telemetry rows to write to {path}")
    with atomic_path(path) as tmp:
        if path.suffix == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            pq.write_table(pa.Table.from_pylist(rows), tmp)
        elif path.suffix == ".csv":
            tmp.write_text(csv_text(rows))
        else:
            raise ValueError(f"telemetry format {path.suffix!r}: use .parquet or .csv")
    return path


def read_rows(path: Path) -> list[dict[str, float]]:
    """Read telemetry written by :func:`write_rows`."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return pq.read_table(path).to_pylist()
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
