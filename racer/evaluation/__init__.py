"""Lap-time evaluation: one lap attempt (the driver every path uses), per-tick telemetry, plots and the
per-corner table."""

from racer.evaluation.laps import LapResult, Step, attempt_race, drive, env_steps, lane_steps
from racer.evaluation.runner import run_laps

__all__ = ["LapResult", "Step", "attempt_race", "drive", "env_steps", "lane_steps", "run_laps"]
