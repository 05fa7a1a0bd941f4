"""Loss modules on synthetic TensorDicts: where gradients go, lambda, beta_BC, the BC weighting, DA-RB's rule, DAgger."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from racer.losses import BCLoss, DAggerLoss, LinearDecay, ResidualSACLoss, SACLoss, critical_states
from racer.models import Student
from racer.models.actor_critic import make_actor, make_critic
from racer.models.residual import make_residual_actor, student_base

B = 32


def batch(obs_dim=32, demo=False, reward_scale=1.0):
    g = torch.Generator().manual_seed(0)
    td = TensorDict(
        {
            "observation": torch.randn(B, obs_dim, generator=g),
            "action": torch.rand(B, 2, generator=g) * 2 - 1,
            "next": TensorDict(
                {
                    "observation": torch.randn(B, obs_dim, generator=g),
                    "reward": torch.randn(B, 1, generator=g) * reward_scale,
                    "done": torch.zeros(B, 1, dtype=torch.bool),
                    "terminated": torch.zeros(B, 1, dtype=torch.bool),
                },
                batch_size=[B],
            ),
        },
        batch_size=[B],
    )
    if demo:
        td["demo_observation"] = torch.randn(B, obs_dim, generator=g)
    return td


def test_sac_networks_and_defaults():
    actor, critic = make_actor(), make_critic()
    # Table 4: 256-256-128 with LayerNorm
    widths = [m.normalized_shape[0] for m in actor.modules() if isinstance(m, torch.nn.LayerNorm)]
    assert widths == [256, 256, 128]
    loss = SACLoss(actor, critic)
    assert loss.target_entropy.item() == -2.0
    out = loss(batch())
    assert {"loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"} <= set(out.keys())
    assert loss.value_estimator.gamma == pytest.approx(0.99)


def residual_loss(**kw):
    """A residual actor that has moved off pi_R = 0 (its mean head perturbed), and its loss."""
    base = Student()
    actor = make_residual_actor(student_base(base))
    with torch.no_grad():
        actor.module[0][1].module.loc.weight.normal_(0.0, 0.1)
    return base, actor, ResidualSACLoss(actor, make_critic(), **kw)


def test_untrained_residual_policy_is_the_base():
    base = Student()
    actor = make_residual_actor(student_base(base))
    td = batch()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        action = actor(td.clone())["action"]
    assert torch.equal(action, base(td["observation"]))


def grads_of(module):
    return {n: (p.grad is not None and p.grad.abs().sum().item() > 0) for n, p in module.named_parameters()}


def test_residual_base_gets_no_gradient():
    base, actor, loss = residual_loss()
    out = loss(batch(demo=True))
    (out["loss_actor"] + out["loss_qvalue"]).backward()
    assert all(p.grad is None for p in base.parameters())
    heads = actor.module[0][1].module
    assert any(p.grad is not None for p in heads.parameters())


def test_anchor_touches_the_mean_only():
    _, actor, loss = residual_loss(beta=LinearDecay(100.0, 0.0, 1000))
    with_demo, without = batch(demo=True), batch()
    torch.manual_seed(1)
    total = loss(with_demo)["loss_actor"]
    torch.manual_seed(1)  # the same action samples: the actor terms cancel
    anchor = total - loss(without)["loss_actor"]
    assert anchor.item() > 0
    heads = actor.module[0][1].module
    for p in heads.parameters():
        p.grad = None
    anchor.backward()
    assert heads.log_std.weight.grad is None or heads.log_std.weight.grad.abs().sum() == 0
    assert heads.log_std.bias.grad is None or heads.log_std.bias.grad.abs().sum() == 0
    assert heads.loc.weight.grad.abs().sum() > 0


def test_lambda_follows_one_over_mean_abs_q():
    _, _, loss = residual_loss()
    td = batch()
    torch.manual_seed(2)
    lam1 = loss(td)["lambda"].item()
    # scale every Q value by 10 (the critic's last layer): lambda drops by 10
    last = loss.qvalue_network_params["module", "net", "9"]  # the critic's output Linear
    last["weight"].data.mul_(10)
    last["bias"].data.mul_(10)
    torch.manual_seed(2)  # the same action samples
    lam10 = loss(td)["lambda"].item()
    assert lam10 == pytest.approx(lam1 / 10, rel=1e-3)
    assert loss.alpha_n == 2.5


def test_beta_schedule():
    beta = LinearDecay(100.0, 0.0, 400_000)
    assert beta(0) == 100.0 and beta(200_000) == 50.0 and beta(400_000) == 0.0 and beta(10**7) == 0.0
    _, _, loss = residual_loss(beta=LinearDecay(100.0, 0.0, 1000))
    loss.set_step(250)
    assert loss(batch(demo=True))["beta_bc"].item() == pytest.approx(75.0)
    with pytest.raises(ValueError, match="steps"):
        LinearDecay(steps=0)


def test_bc_corner_weighting_hand_computed():
    class Zero(torch.nn.Module):
        def forward(self, obs):
            return torch.zeros(obs.shape[:-1] + (2,))

    loss = BCLoss(Zero(), corner_weight=4.0, steer_noise=0.0)
    td = TensorDict(observation=torch.zeros(2, 32), action=torch.tensor([[0.5, 0.2], [0.0, 0.4]]), batch_size=[2])
    # (1 + 4 * 0.5) * (0.25 + 0.04) = 0.87 and (1 + 0) * 0.16 = 0.16 -> mean 0.515
    assert loss(td)["loss_bc"].item() == pytest.approx(0.515)


def test_bc_noise_only_in_training_mode():
    seen = []

    class Spy(torch.nn.Module):
        def forward(self, obs):
            seen.append(obs.clone())
            return torch.zeros(obs.shape[:-1] + (2,))

    loss = BCLoss(Spy())
    td = TensorDict(observation=torch.zeros(64, 32), action=torch.zeros(64, 2), batch_size=[64])
    loss.eval()
    loss(td)
    loss.train()
    loss(td)
    assert seen[0].eq(0).all()
    assert seen[1][:, :31].eq(0).all() and seen[1][:, 31].abs().max() > 0


def test_da_rb_selection_rule_on_a_hand_made_batch():
    teacher = torch.tensor([[0.0, -1.0], [0.0, -0.5], [0.0, 0.5], [0.1, 0.0]])
    learner = torch.tensor([[0.0, 0.0], [0.0, -0.4], [0.0, 1.0], [0.9, 0.0]])
    # brake errors: 1.0, 0.1, 0.0, 0.0 -> above 0.5 * 1.0: only the first
    assert critical_states(learner, teacher, 0.5, "brake").tolist() == [True, False, False, False]
    # all controls: 1.0, 0.1, 0.5, 0.8 -> above 0.5: first and last
    assert critical_states(learner, teacher, 0.5, "all").tolist() == [True, False, False, True]
    assert not critical_states(teacher, teacher, 0.5).any()
    with pytest.raises(ValueError, match="criterion"):
        critical_states(learner, teacher, 0.5, "steer")


class CountingExpert:
    """A ``td -> td`` expert reading a raw field: action = tanh of ("scr", "x"); counts its calls."""

    def __init__(self):
        self.calls = 0

    def __call__(self, td):
        self.calls += 1
        return td.set("action", torch.tanh(td.get(("scr", "x"))))


def visited_states(n=B, obs_dim=32):
    g = torch.Generator().manual_seed(3)
    return TensorDict(
        observation=torch.randn(n, obs_dim, generator=g),
        scr=TensorDict(x=torch.randn(n, 2, generator=g), batch_size=[n]),
        batch_size=[n],
    )


def test_dagger_relabels_once_with_the_experts_action():
    expert = CountingExpert()
    loss = DAggerLoss(Student(), expert)
    td = visited_states()
    assert loss.relabel(td) is td and expert.calls == 1
    assert torch.equal(td["action"], torch.tanh(td["scr", "x"]))
    assert set(td.keys()) == {"observation", "scr", "action"}  # nothing else the expert wrote leaks back
    loss(td)
    loss(td)
    assert expert.calls == 1  # labelled already: forward does not call the expert again
    fresh = visited_states()
    loss(fresh)  # unlabelled: forward relabels, and keeps the label on the batch
    assert expert.calls == 2 and torch.equal(fresh["action"], td["action"])


def test_dagger_equals_bc_on_a_labelled_batch_and_trains_the_student():
    student = Student()
    dagger, bc = DAggerLoss(student, CountingExpert()), BCLoss(student)
    td = batch()
    dagger.eval(), bc.eval()
    assert dagger(td.clone())["loss_dagger"].item() == pytest.approx(bc(td.clone())["loss_bc"].item(), rel=1e-6)
    dagger.train()
    dagger(visited_states())["loss_dagger"].backward()
    assert all(grads_of(student).values())


def test_dagger_critical_option_counts_only_critical_states():
    student = Student()
    td = visited_states()
    DAggerLoss(student, CountingExpert()).relabel(td)
    learner = td["action"].clone()
    learner[:4, 1] = -td["action"][:4, 1].sign()  # the learner disagrees on the first four states only
    td["learner_action"] = learner
    loss = DAggerLoss(student, CountingExpert(), steer_noise=0.0, critical_alpha=0.5, criterion="all")
    mask = critical_states(learner, td["action"], 0.5, "all")
    assert mask.tolist() == [True] * 4 + [False] * (B - 4)
    obs = td["observation"].requires_grad_()
    out = loss(td)
    assert out["critical_fraction"].item() == pytest.approx(mask.float().mean().item())
    # the value is Eq. 7 on the critical states alone, and the others get no gradient
    assert out["loss_dagger"].item() == pytest.approx(BCLoss(student, steer_noise=0.0)(td[mask])["loss_bc"].item())
    out["loss_dagger"].backward()
    assert obs.grad[~mask].eq(0).all() and obs.grad[mask].abs().sum(-1).gt(0).all()
    # no learner_action: the student's own prediction is the learner's; a learner agreeing everywhere: loss 0
    del td["learner_action"]
    assert 0 < loss(td)["critical_fraction"].item() <= 1
    td["learner_action"] = td["action"]
    assert loss(td)["loss_dagger"].item() == 0.0
    with pytest.raises(ValueError, match="alpha"):
        DAggerLoss(student, CountingExpert(), critical_alpha=1.0)
    with pytest.raises(ValueError, match="criterion"):
        DAggerLoss(student, CountingExpert(), critical_alpha=0.5, criterion="steer")


def test_dagger_without_label_or_raw_fields_says_so():
    expert = CountingExpert()
    td = TensorDict(observation=torch.zeros(4, 32), batch_size=[4])
    with pytest.raises(KeyError, match="label 'action' or the entries the expert reads"):
        DAggerLoss(Student(), expert)(td)
    assert "action" not in td.keys()
