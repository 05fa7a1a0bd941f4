"""racer's Optuna sweeper for Hydra multiruns: the search space from sweep overrides, a real 2-trial sweep of
racer.train on TORCS into an RDB study that resumes, and the study in optuna-dashboard."""

import json
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import optuna
import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

from hydra_plugins.racer_optuna_sweeper.optuna_sweeper import distribution

SMALL = ("collector.warmup_steps=150", "replay.size=5000", "logger.log_every=50", "checkpoint_every=0")


def parse(line):
    return distribution(OverridesParser.create().parse_overrides([line])[0])


def test_sweep_overrides_become_optuna_distributions():
    d = optuna.distributions
    assert parse("loss.lr=tag(log, interval(1e-5, 1e-3))") == d.FloatDistribution(1e-5, 1e-3, log=True)
    assert parse("loss.lr=interval(0.1, 0.5)") == d.FloatDistribution(0.1, 0.5)
    assert parse("replay.batch_size=int(interval(64, 512))") == d.IntDistribution(64, 512)
    assert parse("model.layers=range(1, 7, 2)") == d.IntDistribution(1, 5, step=2)
    assert parse("loss.name=choice(sac, residual_sac)") == d.CategoricalDistribution(["sac", "residual_sac"])
    assert parse("seed=1,2,3") == d.CategoricalDistribution([1, 2, 3])


def run_sweep(tmp_path, port, *overrides):
    cmd = [sys.executable, "-m", "racer.train", "-m", "hydra/sweeper=optuna", f"hydra.sweep.dir={tmp_path / 'sweep'}",
           f"hydra.sweeper.storage=sqlite:///{tmp_path / 'study.db'}", "hydra.sweeper.seed=0", f"env.port={port}",
           *SMALL, "+exp=sac", "loss.compile=false", "total_steps=300", *overrides]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.mark.torcs
def test_a_two_trial_sweep_writes_two_runs_and_a_study_that_resumes(tmp_path, port):
    # the objective is an entry the run returns: the number of updates here (a lap needs a longer run)
    run_sweep(tmp_path, port, "hydra.sweeper.n_trials=2", "hydra.sweeper.objective=updates",
              "hydra.sweeper.direction=maximize", "collector.utd=choice(1,2)")  # fmt: skip
    for n in ("0", "1"):
        assert (tmp_path / "sweep" / n / "config.yaml").exists() and (tmp_path / "sweep" / n / "checkpoint" / "state.pt").exists()
    study = optuna.load_study(study_name="racer-sweep", storage=f"sqlite:///{tmp_path / 'study.db'}")
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 2
    for t in study.trials:
        assert t.value > 0 and t.user_attrs["run_dir"] == str(tmp_path / "sweep" / str(t.number))
        assert f"collector.utd={t.params['collector.utd']}" in t.user_attrs["overrides"]
    results = OmegaConf.load(tmp_path / "sweep" / "optimization_results.yaml")
    assert results.complete == 2 and results.best_value == max(t.value for t in study.trials)
    # the same storage and name: one more trial joins the study; no evaluation lap is a failed trial, with why
    run_sweep(tmp_path, port, "hydra.sweeper.n_trials=1", "eval_every=300", "eval_max_ticks=20",
              "loss.lr=interval(1e-4, 1e-3)")  # fmt: skip
    study = optuna.load_study(study_name="racer-sweep", storage=f"sqlite:///{tmp_path / 'study.db'}")
    assert len(study.trials) == 3 and study.trials[2].state == optuna.trial.TrialState.FAIL
    assert "no evaluation lap" in study.trials[2].user_attrs["failure"]
    dashboard_lists(f"sqlite:///{tmp_path / 'study.db'}", port, "racer-sweep")


def dashboard_lists(storage, port, name):
    """optuna-dashboard, on loopback, serves the study ``name`` from ``storage``."""
    exe = str(Path(sys.executable).with_name("optuna-dashboard"))
    proc = subprocess.Popen([exe, storage, "--host", "127.0.0.1", "--port", str(port + 5000)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port + 5000}/api/studies", timeout=5) as r:
                    studies = json.load(r)["study_summaries"]
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.5)
        assert [s["study_name"] for s in studies] == [name]
    finally:
        proc.terminate()
        proc.wait(timeout=30)
