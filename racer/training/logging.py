"""Training logs: CSV files in the run folder, and wandb when asked for (offline unless configured).

    metrics.csv    every ``log_every`` steps: counters, every loss term, alpha, entropy, Q mean,
                   lambda and beta_bc (residual SAC); ppo: once per batch, its loss terms
    episodes.csv   every episode: return, length, end reason, track, where on the lap it ended
    laps.csv       every completed lap: its time
    evals.csv      every evaluation: the deterministic episode's lap time, the metres it drove and how it ended
                   (several tracks: each, and the mean lap and distance)
Every row has ``wall_s``, the run's wall-clock seconds so far (a resumed run goes on from its last kept
row's). Rows are flushed as they are written, so a killed run keeps everything logged so far;
a resumed run first cuts every file back to its checkpoint's ``env_steps``
(:meth:`MetricsLogger.truncate`), so no row is repeated. wandb keeps what it was sent.
"""

from __future__ import annotations

import csv
import os
import time
from dataclasses import dataclass
from pathlib import Path

from racer.atomic import write_csv
from racer.envs import EndReason
from racer.laps import LapResult, mean_lap


@dataclass
class LoggerConfig:
    """``logger``: ``csv`` or ``wandb`` (also writes the CSV; offline unless WANDB_MODE or a key says
    otherwise); a loss row every ``log_every`` env steps."""

    backend: str = "csv"
    project: str = "racer"
    log_every: int = 1000


LOGS = ("metrics", "episodes", "laps", "evals")


class MetricsLogger:
    """Appends rows to the CSV files (and wandb.log when ``backend == "wandb"``)."""

    def __init__(self, run_dir: Path, backend: str = "csv", project: str = "racer", log_every: int = 1000) -> None:
        if backend not in ("csv", "wandb"):
            raise ValueError(f"logger.backend={backend!r}: use 'csv' or 'wandb'")
        self.run_dir = Path(run_dir)
        self.log_every = log_every
        self._files: dict[str, tuple] = {}
        self._start = time.monotonic()
        self._wall = 0.0  # s the run had run before this logger (a resumed run's last kept row)
        self.wandb = None
        if backend == "wandb":
            import wandb

            mode = os.environ.get("WANDB_MODE") or ("online" if os.environ.get("WANDB_API_KEY") else "offline")
            self.wandb = wandb.init(project=project, dir=str(self.run_dir), mode=mode, resume="allow")

    def _write(self, name: str, row: dict) -> None:
        row = {**row, "wall_s": round(self._wall + time.monotonic() - self._start, 3)}
        if name not in self._files:
            path = self.run_dir / f"{name}.csv"
            header = None
            if path.is_file():
                with path.open(newline="") as f:
                    header = next(csv.reader(f), None)
            f = path.open("a", newline="")
            # a file of an earlier run keeps its columns (one without wall_s goes on without it)
            writer = csv.DictWriter(f, fieldnames=header or list(row), extrasaction="ignore", lineterminator="\n")
            if not header:
                writer.writeheader()
            self._files[name] = (f, writer)
        f, writer = self._files[name]
        writer.writerow(row)
        f.flush()
        if self.wandb is not None:
            self.wandb.log({f"{name}/{k}": v for k, v in row.items()}, step=row["env_steps"])

    def truncate(self, env_steps: int) -> None:
        """Drop the rows logged after ``env_steps`` from every CSV (each file rewritten atomically); the clock
        goes on from the latest ``wall_s`` kept."""
        for name in LOGS:
            path = self.run_dir / f"{name}.csv"
            if not path.is_file():
                continue
            with path.open(newline="") as f:
                reader = csv.DictReader(f)
                fields, rows = reader.fieldnames, [r for r in reader if int(r["env_steps"]) <= env_steps]
            self._wall = max([self._wall] + [float(r["wall_s"]) for r in rows if r.get("wall_s")])
            write_csv(path, rows, fields)

    def losses(self, counters: dict, out, q_mean: float) -> None:
        row = dict(counters)
        for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy", "lambda", "beta_bc", "loss_anchor"):
            row[key] = out.get(key).item() if key in out.keys() else ""
        row["q_mean"] = q_mean
        self._write("metrics", row)

    def values(self, counters: dict, values: dict) -> None:
        """A ``metrics.csv`` row of ``values`` (name -> number, or "" for none) beside the counters."""
        self._write("metrics", {**counters, **values})

    def episode(self, counters: dict, ret: float, length: int, reason: int, track: str = "",
                end_m: float | None = None) -> None:  # fmt: skip
        """A row of ``episodes.csv``: the counters, the return, the length (ticks), the end reason's name, the track
        and ``end_m`` (m from the start line where the episode ended, SCR's distFromStart; empty when unknown)."""
        self._write("episodes", {**counters, "return": ret, "length": length, "end_reason": EndReason(reason).name,
                                 "track": track, "end_m": round(end_m, 1) if end_m is not None else ""})  # fmt: skip

    def lap(self, counters: dict, lap_time: float) -> None:
        self._write("laps", {**counters, "lap_time": lap_time})

    def evaluation(self, counters: dict, results: dict[str, LapResult], selection: dict | None = None) -> None:
        """A row of ``evals.csv``: the counters; ``lap_time`` (s, empty without a lap; over several tracks the mean,
        empty unless each lapped), ``distance`` (m driven, over several tracks the mean) and ``end`` (the attempt's
        :attr:`racer.laps.LapResult.outcome`) of the attempts ``results`` (track -> its attempt); with several
        tracks also each one's ``lap_time/TRACK``, ``distance/TRACK`` and ``end/TRACK``; and the selection races'
        totals when there were any."""
        lap = mean_lap(results.values())
        row = {**counters, "lap_time": lap if lap is not None else "",
               "distance": round(sum(r.distance for r in results.values()) / max(len(results), 1), 1)}  # fmt: skip
        if len(results) == 1:
            row["end"] = next(iter(results.values())).outcome
        else:
            for track, r in results.items():
                row[f"lap_time/{track}"] = r.first_lap if r.first_lap is not None else ""
                row[f"distance/{track}"] = round(r.distance, 1)
                row[f"end/{track}"] = r.outcome
        self._write("evals", {**row, **(selection or {})})

    def close(self) -> None:
        for f, _ in self._files.values():
            f.close()
        self._files.clear()
        if self.wandb is not None:
            self.wandb.finish()
