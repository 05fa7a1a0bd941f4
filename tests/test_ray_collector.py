"""collector=ray: off-policy training with TORCS workers on a local Ray cluster (2 workers, each its own TORCS)."""

import subprocess
import sys

import pytest
import torch

from racer.losses.config import ImitationConfig, SACConfig
from racer.training.collection import CollectorConfig
from racer.training.config import TrainConfig
from racer.training.resolve import resolve
from tests.test_train import rows, train


def test_ray_collection_is_refused_where_it_does_not_apply():
    with pytest.raises(ValueError, match="collector=ray collects for"):
        resolve(TrainConfig(loss=ImitationConfig(name="dagger"), collector=CollectorConfig(schedule="ray")))
    with pytest.raises(ValueError, match="collector.num_workers=0"):
        resolve(TrainConfig(loss=SACConfig(), collector=CollectorConfig(schedule="ray", num_workers=0)))



def test_ray_workers_wait_for_the_weight_sync_as_long_as_the_learner():
    """TorchRL's weight sync gives its Gloo connection 60 s, which workers starting on a loaded machine miss: the
    learner and, through their runtime environment, the workers wait WEIGHT_SYNC_TIMEOUT."""
    import ray
    from torchrl.weight_update import _ray

    from racer.training.distributed import WEIGHT_SYNC_TIMEOUT, allow_slow_workers, join_cluster

    allow_slow_workers()
    assert _ray._DIST_TIMEOUT == WEIGHT_SYNC_TIMEOUT
    assert join_cluster(CollectorConfig(schedule="ray", num_workers=1))
    try:
        @ray.remote
        def worker_timeout():
            from torchrl.weight_update import _ray

            return _ray._DIST_TIMEOUT

        assert ray.get(worker_timeout.remote(), timeout=300) == WEIGHT_SYNC_TIMEOUT
    finally:
        ray.shutdown()

@pytest.mark.torcs
def test_sac_on_a_local_ray_cluster_with_two_torcs_workers_checkpoints_and_resumes(tmp_path, port):
    run = tmp_path / "ray"
    args = ("+exp=sac", "collector=ray", "collector.num_workers=2", "collector.frames_per_batch=100",
            "loss.compile=false", "checkpoint_every=200", "eval_every=300")  # fmt: skip
    train(run, port, *args, "total_steps=600", timeout=400)
    state = torch.load(run / "checkpoint" / "state.pt", weights_only=True)
    assert state["counters"]["env_steps"] == 600 and state["counters"]["updates"] == 600 - 256 + 1
    episodes = rows(run / "episodes.csv")
    # random warm-up actions get a car stuck: its episode ends after 251 ticks. Two workers' batches come in
    # turn, so the first episode to end did so after more than its own 251 steps had been received.
    assert episodes and int(episodes[0]["env_steps"]) > int(episodes[0]["length"])
    evals = rows(run / "evals.csv")  # the untrained policy, after 300 steps and the final weights: laps driven here
    assert [int(r["env_steps"]) for r in evals][::2] == [0, 600] and len(evals) == 3
    out = subprocess.run([sys.executable, "-m", "racer.train", f"resume={run}", "total_steps=800", f"env.port={port}",
                          f"hydra.run.dir={tmp_path / 'resume-log'}"], capture_output=True, text=True, timeout=400)  # fmt: skip
    assert out.returncode == 0 and "resumed" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
    final = torch.load(run / "checkpoint" / "state.pt", weights_only=True)["counters"]
    assert final["env_steps"] == 800 and final["updates"] == state["counters"]["updates"] + 200
