"""Where the learner runs: the device option (checked, and the policy that acts across it) and the threads of
the gradient steps. No TORCS: the trainer starts it only at its first reset."""

import os

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from racer.models.actor_critic import make_actor
from racer.training.device import OnDevice
from racer.training.off_policy import OffPolicyTrainer
from racer.losses.config import SACConfig
from racer.training.collection import CollectorConfig, ReplayConfig
from racer.training.config import TrainConfig
from racer.training.device import learner_device
from racer.training.resolve import resolve


def test_on_device_policy_writes_the_actors_outputs_and_keeps_the_rest():
    torch.manual_seed(0)
    actor = make_actor()
    obs = torch.randn(32)
    td = TensorDict(observation=obs, scr=TensorDict(angle=torch.ones(1)))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        direct = actor(TensorDict(observation=obs.clone()))
        out = OnDevice(actor, "cpu")(td)
    assert out is td and torch.equal(out["action"], direct["action"])
    assert out["scr", "angle"].item() == 1.0 and out["action"].device == torch.device("cpu")


def test_learner_device_names_the_bad_value_and_the_fix():
    assert learner_device("cpu") == "cpu"
    with pytest.raises(ValueError, match="'banana' is not a torch device"):
        learner_device("banana")
    with pytest.raises(ValueError, match="runs on cpu or cuda"):
        learner_device("meta")
    if torch.cuda.is_available():
        assert learner_device("cuda:0") == "cuda:0"
    else:
        with pytest.raises(ValueError, match=r"torch.cuda.is_available\(\) is False"):
            learner_device("cuda")


def test_update_threads_are_checked_and_resolved():
    with pytest.raises(ValueError, match="collector.update_threads=-1"):
        resolve(TrainConfig(loss=SACConfig(), collector=CollectorConfig(update_threads=-1)))
    assert CollectorConfig().gradient_threads(1) == 1
    assert CollectorConfig(update_threads=3).gradient_threads(1) == 3
    assert CollectorConfig(update_threads=0).gradient_threads(1) == len(os.sched_getaffinity(0))


def test_gradient_steps_run_on_their_threads_and_collection_keeps_its_own(tmp_path):
    cfg = TrainConfig(loss=SACConfig(), collector=CollectorConfig(update_threads=2), replay=ReplayConfig(size=512, batch_size=16))
    trainer = OffPolicyTrainer(resolve(cfg), tmp_path)
    seen = []
    step = trainer.learner

    def recording(buffer, demo):
        seen.append(torch.get_num_threads())
        return step(buffer, demo)

    trainer.learner = recording
    n = 64
    trainer.buffer.extend(TensorDict(
        observation=torch.randn(n, 32), action=torch.rand(n, 2) * 2 - 1,
        next=TensorDict(observation=torch.randn(n, 32), reward=torch.randn(n, 1), done=torch.zeros(n, 1, dtype=torch.bool),
                        terminated=torch.zeros(n, 1, dtype=torch.bool), batch_size=[n]),
        batch_size=[n],
    ))  # fmt: skip
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = trainer.update(3)
        assert seen == [2, 2, 2] and torch.get_num_threads() == 1
        assert torch.isfinite(out["loss_qvalue"]) and trainer.counters["updates"] == 3
    finally:
        torch.set_num_threads(before)
        trainer.logger.close()
        trainer.env.close()
