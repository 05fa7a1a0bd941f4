"""Evaluation: one lap attempt (the driver every path uses), per-tick telemetry, plots and the per-corner
table; races in traffic with a result per car and race (:mod:`racer.evaluation.races`)."""

from racer.laps import LapResult, Step, attempt_race, drive, env_steps, lane_steps
from racer.evaluation.races import CarResult, results_table, run_races
from racer.evaluation.runner import run_laps

__all__ = ["CarResult", "LapResult", "Step", "attempt_race", "drive", "env_steps", "lane_steps", "results_table",
           "run_laps", "run_races"]
