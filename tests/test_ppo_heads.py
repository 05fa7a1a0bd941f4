"""PPO's action heads: samples within bounds, log-probs and entropies against SciPy, deterministic actions."""

import math

import numpy as np
import pytest
import torch
from scipy import stats as st
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss

from racer.models.ppo import DISTRIBUTIONS, IntervalBeta, ParamHead, make_ppo_actor, make_shared_value, make_value


def _sample(actor, n=4000, obs_dim=8):
    td = TensorDict({"observation": torch.randn(n, obs_dim)}, [n])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        return actor(td)


@pytest.mark.parametrize("name", ["tanh_normal", "truncated_normal", "beta"])
def test_bounded_heads_sample_inside_the_interval(name):
    out = _sample(make_ppo_actor(8, 2, name, (16,)))
    assert out["action"].shape == (4000, 2) and out["action_log_prob"].shape == (4000,)
    assert out["action"].abs().max() <= 1.0 and torch.isfinite(out["action_log_prob"]).all()
    assert out["action"].std() > 0.3  # a first policy that explores


def test_the_normal_head_is_unbounded_and_its_log_prob_is_the_unclipped_samples():
    out = _sample(make_ppo_actor(8, 1, "normal", (16,)))
    a, loc, scale = out["action"][:, 0], out["loc"][:, 0], out["scale"][:, 0]
    assert (a.abs() > 1).float().mean() > 0.2  # about a third of N(0, 1) lies beyond the bounds
    ref = st.norm.logpdf(a.numpy(), loc.numpy(), scale.numpy())
    np.testing.assert_allclose(out["action_log_prob"].numpy(), ref, rtol=1e-4, atol=1e-4)


def test_interval_beta_against_scipy():
    c1, c0 = torch.tensor([[2.0, 1.5]]), torch.tensor([[3.0, 1.2]])
    dist = IntervalBeta(c1, c0, -1.0, 1.0)
    x = torch.tensor([[0.3, -0.8]])
    ref = st.beta.logpdf((x.numpy() + 1) / 2, c1.numpy(), c0.numpy()).sum() - 2 * math.log(2)
    assert dist.log_prob(x).item() == pytest.approx(ref, rel=1e-5)
    ref_h = st.beta.entropy(c1.numpy(), c0.numpy()).sum() + 2 * math.log(2)
    assert dist.entropy().item() == pytest.approx(ref_h, rel=1e-5)
    # mode (alpha - 1) / (alpha + beta - 2) on [0, 1], mapped to [-1, 1]
    np.testing.assert_allclose(dist.mode.numpy(), [[2 * (1 / 3) - 1, 2 * (0.5 / 0.7) - 1]], rtol=1e-6)
    assert dist.deterministic_sample is not None and torch.equal(dist.deterministic_sample, dist.mode)
    s = dist.sample((20000,))
    assert s.min() >= -1 and s.max() <= 1
    np.testing.assert_allclose(s.mean(0).numpy(), dist.mean.numpy(), atol=0.02)
    # the closed-form entropy is what sampling estimates
    assert (-dist.log_prob(s).mean()).item() == pytest.approx(dist.entropy().item(), abs=0.03)
    with pytest.raises(ValueError, match="high > low"):
        IntervalBeta(c1, c0, 1.0, 1.0)


def test_beta_concentrations_stay_above_one():
    head = ParamHead(4, 2, "beta", (8,))
    with torch.no_grad():
        head.out.bias.fill_(-50.0)  # softplus(-50) + 1 -> 1, never below
        c1, c0 = head(torch.randn(10, 4))
    assert (c1 >= 1).all() and (c0 >= 1).all()
    with pytest.raises(ValueError, match="choose one of"):
        ParamHead(4, 2, "gamma")


@pytest.mark.parametrize("name", sorted(DISTRIBUTIONS))
def test_deterministic_actions_are_repeatable_and_inside_for_bounded_heads(name):
    actor = make_ppo_actor(8, 2, name, (16,))
    td = TensorDict({"observation": torch.randn(6, 8)}, [6])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = actor(td.clone())["action"], actor(td.clone())["action"]
    assert torch.equal(a, b)
    if name != "normal":
        assert a.abs().max() <= 1.0


@pytest.mark.parametrize("name", sorted(DISTRIBUTIONS))
def test_clip_ppo_loss_steps_each_head_toward_an_advantaged_action(name):
    """One action is better (advantage +1 where its steer > 0): a few gradient steps raise its probability."""
    torch.manual_seed(0)
    actor, value = make_ppo_actor(8, 1, name, (32,)), make_value(8, (32,))
    batch = _sample(actor, n=512)
    batch["advantage"] = torch.where(batch["action"] > 0, 1.0, -1.0)
    batch["value_target"] = torch.zeros(512, 1)
    loss = ClipPPOLoss(actor, value, clip_epsilon=0.2, entropy_coeff=0.0, normalize_advantage=False)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    before = _sample(actor, n=2000)["action"].mean().item()
    for _ in range(20):
        out = loss(batch)
        opt.zero_grad()
        (out["loss_objective"] + out["loss_critic"]).backward()
        opt.step()
    after = _sample(actor, n=2000)["action"].mean().item()
    assert after > before + 0.05


def test_a_shared_cnn_runs_once_a_minibatch_and_both_losses_train_it():
    """model.share_cnn: the critic is one linear layer on the features the actor's pass wrote; the whole value
    network (GAE's) is that layer on the actor's CNN; the value loss alone moves the CNN."""
    torch.manual_seed(0)
    shape = (3, 24, 24)
    actor = make_ppo_actor(8, 1, "beta", image_shape=shape, share_features=True)
    critic, whole = make_shared_value(actor)
    encoder = actor.module[0].module.trunk
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.1, entropy_coeff=0.0, critic_coeff=0.5, loss_critic_type="l2")
    own = sum(p.numel() for p in actor.parameters()) + encoder.features + 1  # the actor's, then the value head
    assert sum(p.numel() for p in loss.parameters()) == own
    n = 16
    images = torch.rand(n, *shape)
    with torch.no_grad():
        td = actor(TensorDict({"image": images}, [n]))
        values = whole(TensorDict({"image": images}, [n]))
    assert "features" not in values.keys()  # GAE's pass writes only the value
    assert torch.allclose(values["state_value"], critic.module(encoder(images)))
    td = td.exclude("features")
    td["advantage"], td["value_target"] = torch.zeros(n, 1), torch.randn(n, 1)
    calls = []
    handle = encoder.register_forward_hook(lambda *_: calls.append(1))
    out = loss(td)
    handle.remove()
    assert len(calls) == 1  # one CNN pass for the policy and the value terms
    out["loss_critic"].backward()  # zero advantages: the objective gives no gradient, the value loss does
    grad = encoder.last_conv.weight.grad
    assert grad is not None and grad.abs().sum() > 0
    with pytest.raises(ValueError, match="share_features=True"):
        make_shared_value(make_ppo_actor(8, 1, "beta", image_shape=shape))
    with pytest.raises(ValueError, match="model.share_cnn=true: only a camera policy"):
        make_ppo_actor(8, 1, "beta", share_features=True)
