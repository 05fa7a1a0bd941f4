"""Lap-time evaluation: driving laps, per-tick telemetry, plots and the per-corner table."""

from racer.evaluation.runner import run_laps

__all__ = ["run_laps"]
