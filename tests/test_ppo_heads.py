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
from racer.models.truncated_normal import TruncatedNormal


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


#: (loc, scale) of the truncated head on [-1, 1]: inside, at a bound, and 7 to 22 scales past one (where
#: TorchRL's TruncatedNormal holds its normaliser at 1e-6 and its log-prob is off by up to hundreds of nats)
TRUNCATED = [(0.0, 1.0), (0.5, 0.3), (-0.5, 0.3), (1.0, 0.0135), (1.1, 0.0135), (1.3, 0.0135), (-1.3, 0.0135),
             (3.0, 1.0), (-3.0, 1.0), (-1.5, 7.389), (1.2, math.exp(-5))]


@pytest.mark.parametrize("loc, scale", TRUNCATED)
def test_truncated_normal_against_scipy(loc, scale):
    """Log-prob, entropy and mean are scipy's truncnorm's; samples lie inside, and their mean and mean surprise
    are the mean and the entropy."""
    torch.manual_seed(0)
    dist = TruncatedNormal(torch.tensor([[loc]]), torch.tensor([[scale]]), -1.0, 1.0)
    a, b = (-1 - loc) / scale, (1 - loc) / scale
    ref = st.truncnorm(a, b, loc=loc, scale=scale)
    x = np.array([-1.0, -0.9990234375, 0.0, 0.5, 0.9990234375, 1.0])  # (exact in float32)
    got = [dist.log_prob(torch.tensor([[v]], dtype=torch.float32)).item() for v in x]
    np.testing.assert_allclose(got, ref.logpdf(x), rtol=1e-5, atol=1e-4)
    h = dist.entropy().item()
    with np.errstate(all="ignore"):  # far past a bound scipy's entropy is nan: there the samples' check it alone
        ref_h = ref.entropy()
    assert np.isnan(ref_h) or h == pytest.approx(ref_h, rel=1e-5, abs=1e-5)
    assert dist.mean.item() == pytest.approx(ref.mean(), rel=1e-6, abs=1e-6)
    assert torch.equal(dist.deterministic_sample, dist.mean)
    s = dist.sample((20000,))
    assert s.shape == (20000, 1, 1) and s.dtype == torch.float32 and s.min() >= -1 and s.max() <= 1
    assert s.mean().item() == pytest.approx(ref.mean(), abs=5 * ref.std() / math.sqrt(20000) + 1e-7)
    surprise = -dist.log_prob(s)  # its mean estimates the entropy
    assert surprise.mean().item() == pytest.approx(h, abs=5 * surprise.std().item() / math.sqrt(20000) + 1e-4)


def test_truncated_normal_far_past_a_bound_stays_finite_and_differentiable():
    """Where Phi underflows even in float64 (a bound 390 and 6,000 scales past loc), the distribution is an
    exponential at the bound: samples sit there, and log-prob, entropy, mean and their gradients are finite."""
    loc = torch.tensor([[40.0, -40.0]], requires_grad=True)
    scale = torch.tensor([[0.1, math.exp(-5)]], requires_grad=True)
    dist = TruncatedNormal(loc, scale, -1.0, 1.0)
    s = dist.sample((1000,))
    assert (s[..., 0] > 0.99).all() and (s[..., 0] <= 1).all() and (s[..., 1] < -0.9999).all()
    # the rate of the exponential is |b| / scale: its mean distance from the bound is scale / |b|
    assert (1 - s[..., 0]).mean().item() == pytest.approx(0.1 / 390, rel=0.1)
    total = dist.log_prob(s[0]) + dist.entropy() + dist.mean.sum()
    total.sum().backward()
    assert torch.isfinite(total).all() and torch.isfinite(loc.grad).all() and torch.isfinite(scale.grad).all()
    with pytest.raises(ValueError, match="high > low"):
        TruncatedNormal(loc, scale, 1.0, -1.0)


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


def test_a_loss_that_overflows_is_refused_before_the_weights_change():
    """A sample whose stored log-prob is far below its log-prob now (-1000: the ratio overflows to inf) makes the
    clipped objective infinite where its advantage is negative: gradient_step raises and takes no step."""
    from racer.training.on_policy import gradient_step

    torch.manual_seed(0)
    actor, value = make_ppo_actor(8, 1, "normal", (32,)), make_value(8, (32,))
    batch = _sample(actor, n=64)
    batch["advantage"], batch["value_target"] = -torch.ones(64, 1), torch.zeros(64, 1)
    loss = ClipPPOLoss(actor, value, clip_epsilon=0.2, entropy_coeff=0.01, normalize_advantage=False)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    gradient_step(loss, opt, batch, max_grad_norm=0.5)  # finite: a step
    before = [q.detach().clone() for q in loss.parameters()]
    batch["action_log_prob"][3] = -1000.0
    with pytest.raises(ValueError, match=r"the PPO loss is not finite \{'loss_objective': inf.*the step is refused"):
        gradient_step(loss, opt, batch, max_grad_norm=0.5)
    assert all(torch.equal(a, b) for a, b in zip(before, loss.parameters()))


def test_a_minibatch_past_max_kl_takes_no_step():
    """With max_kl, a minibatch whose kl_approx (stored log-prob minus the current one) exceeds it is not
    stepped on and the weights stay; under it, or without max_kl, the step is taken."""
    from racer.training.on_policy import gradient_step

    torch.manual_seed(0)
    actor, value = make_ppo_actor(8, 1, "normal", (32,)), make_value(8, (32,))
    batch = _sample(actor, n=64)
    batch["advantage"], batch["value_target"] = torch.ones(64, 1), torch.zeros(64, 1)
    batch["action_log_prob"] = batch["action_log_prob"] + 0.5  # kl_approx 0.5 nats
    loss = ClipPPOLoss(actor, value, clip_epsilon=0.2, entropy_coeff=0.0, normalize_advantage=False)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    before = [q.detach().clone() for q in loss.parameters()]
    out, stepped = gradient_step(loss, opt, batch, max_grad_norm=0.5, max_kl=0.4)
    assert not stepped and abs(float(out["kl_approx"]) - 0.5) < 1e-4
    assert all(torch.equal(a, b) for a, b in zip(before, loss.parameters()))
    _, stepped = gradient_step(loss, opt, batch, max_grad_norm=0.5, max_kl=0.6)
    assert stepped and not all(torch.equal(a, b) for a, b in zip(before, loss.parameters()))
    assert gradient_step(loss, opt, batch, max_grad_norm=0.5)[1]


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
