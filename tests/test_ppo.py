"""PPO on real TORCS: each head learns seed 003's steering task over its first batches; a run resumes and its
weights drive racer.evaluate."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from racer.models.ppo import DISTRIBUTIONS

pytestmark = pytest.mark.torcs


def train(run_dir, port, *overrides, timeout=600):
    cmd = [sys.executable, "-m", "racer.train", f"hydra.run.dir={run_dir}", f"env.port={port}", *overrides]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("head", sorted(DISTRIBUTIONS))
def test_ppo_steer_improves_its_return(tmp_path, port, head):
    """8 batches of 1,024 steps from two TORCS instances: the episodes of the last 3,072 steps earn at least
    1.5 times the return of the first four (seed 0: 2.1x for beta, 6-14x for the others)."""
    run = tmp_path / head
    train(run, port, "+exp=ppo_steer", f"model.distribution={head}", "seed=0", "total_steps=8192",
          "loss.frames_per_batch=1024", "eval_every=0", "checkpoint_every=0")  # fmt: skip
    episodes = rows(run / "episodes.csv")
    early = [float(r["return"]) for r in episodes[:4]]
    late = [float(r["return"]) for r in episodes if int(r["env_steps"]) > 8192 - 3072]
    assert len(early) == 4 and late, episodes
    assert sum(late) / len(late) > 1.5 * sum(early) / len(early), [round(float(r["return"])) for r in episodes]
    metrics = rows(run / "metrics.csv")
    assert len(metrics) == 8 and {"loss_objective", "loss_critic", "entropy", "kl_approx", "clip_fraction"} <= set(metrics[0])
    assert all(r["end_reason"] in ("OFF_TRACK", "LAP", "MAX_TICKS", "STUCK", "BACKWARDS") for r in episodes)


def test_ppo_full_task_resumes_and_its_weights_drive_evaluate(tmp_path, port):
    """The 2-dim task with VecNorm: a checkpoint at 1,024 steps, resumed to 2,048 (no log row repeated, the
    statistics restored), then racer.evaluate policy=run drives its weights."""
    run = tmp_path / "ppo"
    common = ("loss.frames_per_batch=512", "loss.epochs=2", "eval_every=1024", "eval_max_ticks=200")
    train(run, port, "+exp=ppo", "total_steps=1024", "checkpoint_every=1024", *common)
    state = torch.load(run / "checkpoint" / "state.pt", weights_only=True)
    assert state["counters"]["env_steps"] == 1024 and state["obs_norm"]["loc"].shape == (32,)
    assert torch.isfinite(state["obs_norm"]["scale"]).all() and (state["obs_norm"]["scale"] > 0).all()
    assert not (run / "checkpoint" / "replay").exists()
    train(run, port, f"resume={run}", "total_steps=2048")
    state = torch.load(run / "checkpoint" / "state.pt", weights_only=True)
    assert state["counters"]["env_steps"] == 2048
    steps = [int(r["env_steps"]) for r in rows(run / "metrics.csv")]
    assert steps == [512, 1024, 1536, 2048]
    evals = rows(run / "evals.csv")
    assert [int(r["env_steps"]) for r in evals] == [0, 1024, 2048]
    # each evaluation's attempt: its end and the metres it drove (200 ticks from a standing start: no lap, moved)
    assert all(r["end"] in ("tick limit", "failed: OFF_TRACK", "failed: STUCK", "failed: BACKWARDS") for r in evals)
    assert all(float(r["distance"]) >= 0.0 and r["lap_time"] == "" for r in evals), evals
    assert evaluate(tmp_path / "eval", port, run)["ticks"] == 100
    # a steering-only run: its policy brings the constant-speed pedals, so the 2-dim stack of racer.evaluate drives it.
    # Its training episodes start after a lead-in of 200-300 m (episodes.csv: where each ended on the lap), its
    # evaluations at the grid (200 ticks from a standing start: well short of 200 m).
    steer = tmp_path / "steer"
    train(steer, port, "+exp=ppo_steer", "total_steps=512", "loss.frames_per_batch=512", "loss.epochs=1",
          "eval_every=512", "eval_max_ticks=200", "env.lead_in=[200,300]")  # fmt: skip
    episodes = rows(steer / "episodes.csv")
    assert episodes and all(200.0 < float(r["end_m"]) < 1000.0 for r in episodes), episodes
    assert all(0.0 <= float(r["distance"]) < 100.0 for r in rows(steer / "evals.csv"))
    summary = evaluate(tmp_path / "eval-steer", port, steer)
    assert summary["ticks"] == 100 and summary["top_speed"] > 20.0  # km/h: the pedals drove it off the grid


def evaluate(out, port, run):
    """``python -m racer.evaluate policy=run`` for 100 synchronous ticks; its summary.json."""
    cmd = [sys.executable, "-m", "racer.evaluate", f"hydra.run.dir={out}", f"env.port={port}", "env.timeout_us=0",
           "env.termination.max_ticks=100", "telemetry.plots=false", "policy=run", f"run={run}"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((Path(out) / "summary.json").read_text())
    assert summary["policy"] == f"run {run}"
    return summary


def test_ppo_settings_errors_name_the_fix(tmp_path, port):
    bad = [
        (("+exp=ppo", "model.distribution=gamma"), "model.distribution='gamma'"),
        (("+exp=ppo", "loss.frames_per_batch=1025"), "multiple of collector.envs=2"),
        (("+exp=sac", "collector.envs=2"), "collector.envs=2"),
        (("+exp=sac", "transforms.constant_speed=60"), "steering-only task"),
        (("+exp=ppo", "model.share_cnn=true"), "model.share_cnn=true shares a camera PPO actor's CNN"),
        (("+exp=ppo_steer", "loss.stop_at_lap=true", "eval_every=0"), "loss.stop_at_lap=true ends the run"),
        (("+exp=ppo", "loss.target_kl=0"), "loss.target_kl=0.0: give a KL bound in nats > 0"),
    ]
    for overrides, message in bad:
        cmd = [sys.executable, "-m", "racer.train", f"hydra.run.dir={tmp_path / 'x'}", f"env.port={port}", *overrides]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and message in proc.stderr, (overrides, proc.stderr[-1500:])


@pytest.mark.parametrize("stop", [True, False])
def test_stop_at_lap_ends_the_run_at_the_first_evaluation_that_laps(stop):
    """The loop of PPOTrainer.run on stand-in batches (the real ones are the tests above): with
    loss.stop_at_lap it checkpoints and ends after the evaluation that lapped, else it runs its steps."""
    from types import SimpleNamespace

    from racer.training.on_policy import PPOTrainer

    class Loop(PPOTrainer):
        def __init__(self):
            self.s = SimpleNamespace(total_steps=10_000, eval_every=1000, checkpoint_every=0,
                                     loss=SimpleNamespace(stop_at_lap=stop), model=SimpleNamespace(distribution="beta"))  # fmt: skip
            self.counters = {"env_steps": 0, "updates": 0, "episodes": 0}
            self.laps = iter([None, None, 221.5] + [222.0] * 20)
            self.eval_lap = self.eval_distance = self.last_eval = self.best_lap = self.first_lap_steps = None
            self.logger, self.env = SimpleNamespace(values=lambda *a: None), SimpleNamespace(reset=lambda: None)
            self.evaluated, self.checkpoints = [], []

        def collect(self, td):
            self.counters["env_steps"] += 1024
            return None, None, []

        def learn(self, batch):
            self.counters["updates"] += 80
            return {}

        def evaluate(self):
            return next(self.laps)

        def record_evaluation(self, lap):
            self.eval_lap, self.last_eval = lap, self.counters["updates"]
            self.evaluated.append((self.counters["env_steps"], lap))

        def checkpoint(self):
            self.checkpoints.append(self.counters["env_steps"])

        def close(self):
            pass

    loop = Loop()
    out = loop.run()
    if stop:
        assert loop.evaluated == [(0, None), (1024, None), (2048, 221.5)]
        assert out["env_steps"] == 2048 and loop.checkpoints == [2048]
    else:
        assert out["env_steps"] == 10_240 and len(loop.evaluated) == 11 and loop.checkpoints == [10_240]
