"""The transform stack on real TORCS: specs, aids in the loop, noise in training mode only."""

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from racer.envs import TorcsEnv
from racer.transforms import TransformsConfig, build_transforms

pytestmark = pytest.mark.torcs


def full_throttle(td):
    return td.set("action", torch.zeros(td.batch_size + (2,)).index_fill_(-1, torch.tensor([1]), 1.0))


def test_stack_with_normalisation_passes_the_spec_check(port):
    env = TransformedEnv(TorcsEnv(port=port), build_transforms(TransformsConfig(vecnorm=True, reward_clip=10.0)))
    try:
        check_env_specs(env)
        assert env.action_spec.shape == (2,)
        td = env.rollout(200, full_throttle)
    finally:
        env.close()
    assert td["next", "reward"].abs().max().item() <= 10.0
    assert td["next", "observation"].shape == (len(td), 32)


def test_aids_in_the_loop(port):
    env = TransformedEnv(TorcsEnv(port=port), build_transforms())
    try:
        td = env.rollout(400, full_throttle, break_when_any_done=True)
    finally:
        env.close()
    steer = td["next", "observation"][:, 31]  # the command actually sent, as the next observation sees it
    # launch assist: on the grid at trackPos +0.333 the car is steered right, toward the axis
    assert steer[0].item() == pytest.approx(-0.1, abs=0.002)
    gears = td["next", "scr", "gear"].flatten()
    assert gears.max().item() >= 2, "the gearbox never shifted up at full throttle"


def test_prev_steer_noise_only_in_training_mode(port):
    env = TransformedEnv(TorcsEnv(port=port), build_transforms())
    try:
        env.transform.eval()
        clean = env.rollout(30, full_throttle)["next", "observation"][:, 31]
        env.transform.train()
        noisy = env.rollout(30, full_throttle)["next", "observation"][:, 31]
    finally:
        env.close()
    assert clean[:20].allclose(torch.full((20,), clean[0].item()))  # launch assist: a constant command
    assert (noisy - clean).abs().max().item() > 0.01


def test_advance_gives_the_next_input_step_mdp_gives(port):
    """racer.envs.step.advance, the trainers' step, against TorchRL's step_mdp on real steps through the stack:
    the same keys and the same tensors, so each step of a loop drives the same as under step_mdp."""
    from torchrl.envs.utils import step_mdp

    from racer.envs.step import advance

    env = TransformedEnv(TorcsEnv(port=port), build_transforms())
    env.transform.train()
    try:
        td = env.reset()
        for _ in range(50):
            out = env.step(full_throttle(td))
            fast, ref = advance(out), step_mdp(out)
            assert set(fast.keys(True, True)) == set(ref.keys(True, True))
            assert all(fast.get(k) is ref.get(k) for k in ref.keys(True, True))
            td = fast
    finally:
        env.close()
    assert td["episode", "ticks"].item() == 50  # the per-episode totals travel through advance
