"""Loss modules on synthetic TensorDicts: where gradients go, lambda, beta_BC, the BC weighting, DA-RB's rule, DAgger."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from racer.losses import BCLoss, DAggerLoss, LinearDecay, ResidualSACLoss, SACLoss, critical_states
from racer.models import Student
from racer.models.actor_critic import make_actor, make_critic
from racer.models.residual import make_residual_actor, residual_student, student_base
from racer.transforms import ObservationLayout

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


def test_traffic_weight_hand_computed_and_refused_without_opponent_sectors():
    class Zero(torch.nn.Module):
        stage = 2

        def forward(self, obs):
            return torch.zeros(obs.shape[:-1] + (2,))

    obs = torch.ones(2, 68)  # every sector at 200 m: nobody there
    obs[0, 50] = 5.0 / 200.0  # a car 5 m away: closeness 1 - 5/20 = 0.75
    td = TensorDict(observation=obs, action=torch.tensor([[0.0, 0.4], [0.0, 0.4]]), batch_size=[2])
    # (1 + 2 * 0.75) * 0.16 = 0.4 and 1 * 0.16 -> mean 0.28; without the weight both are 0.16
    assert BCLoss(Zero(), steer_noise=0.0, traffic_weight=2.0)(td)["loss_bc"].item() == pytest.approx(0.28)
    assert DAggerLoss(Zero(), None, steer_noise=0.0, traffic_weight=2.0)(td)["loss_dagger"].item() == pytest.approx(0.28)
    assert BCLoss(Zero(), steer_noise=0.0)(td)["loss_bc"].item() == pytest.approx(0.16)
    with pytest.raises(ValueError, match="stage 1.*transforms.stage=2"):
        DAggerLoss(Student(), None, traffic_weight=2.0)
    with pytest.raises(ValueError, match=">= 0"):
        BCLoss(Zero(), traffic_weight=-1.0)
    # a 40 m range: closeness 1 - 5/40 = 0.875 -> (1 + 2 * 0.875) * 0.16 = 0.44, mean with 0.16 = 0.3
    ranged = DAggerLoss(Zero(), None, steer_noise=0.0, traffic_weight=2.0, traffic_range=40.0)
    assert ranged(td)["loss_dagger"].item() == pytest.approx(0.3)
    assert BCLoss(Zero(), steer_noise=0.0, traffic_weight=2.0, traffic_range=40.0)(td)["loss_bc"].item() == pytest.approx(0.3)
    with pytest.raises(ValueError, match=r"traffic_range=0.0.*\(0, 200\]"):
        DAggerLoss(Zero(), None, traffic_weight=2.0, traffic_range=0.0)
    from racer.losses.config import ImitationConfig

    with pytest.raises(ValueError, match=r"traffic_range=250.0.*\(0, 200\]"):  # the config, before any car drives
        ImitationConfig(name="dagger", traffic_range=250.0)
    with pytest.raises(ValueError, match=">= 0"):
        ImitationConfig(name="dagger", traffic_weight=-1.0)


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


# -- the update step (racer.training.update) -----------------------------------------------------------------------


def filled_buffer(folder, size=150, n=200):
    """A memmap buffer (the trainer's) of ``size`` transitions after ``n`` adds (so it has wrapped round)."""
    from racer.training.builders import make_replay_buffer

    buffer = make_replay_buffer(size, B, folder)
    g = torch.Generator().manual_seed(5)
    for _ in range(n):
        nxt = {"observation": torch.randn(32, generator=g), "reward": torch.randn(1, generator=g),
               "done": torch.zeros(1, dtype=torch.bool), "terminated": torch.rand(1, generator=g) < 0.1}  # fmt: skip
        buffer.add(TensorDict(observation=torch.randn(32, generator=g), action=torch.rand(2, generator=g) * 2 - 1,
                              next=nxt, batch_size=[]))  # fmt: skip
    return buffer


def learner_setup(kind, folder, fused=False):
    """(loss, optimisers, updater, buffer) as the trainer builds them, from seed 0."""
    from racer.losses import soft_update
    from racer.training.builders import make_optimisers

    torch.manual_seed(0)
    if kind == "sac":
        loss = SACLoss(make_actor(), make_critic())
    else:
        actor = make_residual_actor(student_base(Student()))
        loss = ResidualSACLoss(actor, make_critic(), beta=LinearDecay(100.0, 0.0, 10))
    optimisers = make_optimisers(loss, 3e-4, fixed_alpha=kind != "sac", fused=fused)
    return loss, optimisers, soft_update(loss), filled_buffer(folder)


def old_update(loss, optimisers, updater, buffer, demo):
    """OffPolicyTrainer.update's step before racer.training.update, verbatim."""
    batch = buffer.sample()
    if demo is not None:
        batch["demo_observation"] = demo[torch.randint(len(demo), (B,))]
    out = loss(batch)
    for opt in optimisers.values():
        opt.zero_grad()
    total = out["loss_actor"] + out["loss_qvalue"] + (out["loss_alpha"] if "alpha" in optimisers else 0)
    total.backward()
    for opt in optimisers.values():
        opt.step()
    updater.step()
    return out


def run_updates(kind, folder, step_fn, n=4):
    loss, optimisers, updater, buffer = learner_setup(kind, folder)
    demo = torch.randn(64, 32, generator=torch.Generator().manual_seed(9)) if kind == "residual" else None
    step = step_fn(loss, optimisers, updater)
    torch.manual_seed(1)
    for i in range(n):
        if demo is not None:
            loss.set_step(3 * i)
        out = step(buffer, demo)
    return loss, optimisers, out, torch.get_rng_state()


@pytest.mark.parametrize("kind", ["sac", "residual"])
def test_update_step_is_the_old_loop_bit_for_bit(tmp_path, kind):
    from racer.training.update import SACUpdate

    old = run_updates(kind, tmp_path / "old", lambda l, o, u: lambda b, d: old_update(l, o, u, b, d))
    new = run_updates(kind, tmp_path / "new", lambda l, o, u: SACUpdate(l, o, u, B))
    (loss_a, opt_a, out_a, rng_a), (loss_b, opt_b, out_b, rng_b) = old, new
    state_a, state_b = loss_a.state_dict(), loss_b.state_dict()
    assert state_a.keys() == state_b.keys() and all(torch.equal(state_a[k], state_b[k]) for k in state_a)
    for name in opt_a:  # Adam's moments and step counts too
        sa, sb = opt_a[name].state_dict()["state"], opt_b[name].state_dict()["state"]
        assert all(torch.equal(sa[i][k], sb[i][k]) for i in sa for k in sa[i])
    assert all(torch.equal(out_a[k], out_b[k]) for k in out_a.keys(True, True))
    assert torch.equal(rng_a, rng_b)  # the same draws: a resumed run continues the same random stream


def test_a_loss_that_is_not_finite_is_reported_with_its_terms(tmp_path):
    """SACUpdate.check_finite passes a finite step's output and names the terms and the update of one that is not
    (here an infinite reward in the buffer makes the critic's loss infinite)."""
    from racer.training.update import SACUpdate

    loss, optimisers, updater, buffer = learner_setup("sac", tmp_path)
    learner = SACUpdate(loss, optimisers, updater, B)
    learner.check_finite(learner(buffer), updates=1)
    buffer.storage._storage["next", "reward"][:] = math.inf
    infinite = r"the SAC loss is not finite \{'loss_actor': .*'loss_qvalue': (inf|nan).* at update 2"
    with pytest.raises(ValueError, match=infinite):
        learner.check_finite(learner(buffer), updates=2)


def test_replay_sampler_is_the_buffers_sample(tmp_path):
    from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer

    from racer.training.update import ReplaySampler

    sampler = ReplaySampler(B)
    for buffer in (filled_buffer(tmp_path / "a"), filled_buffer(tmp_path / "b", size=500, n=40)):  # wrapped, partial
        assert ReplaySampler.fast_path(buffer)
        for _ in range(3):
            state = torch.get_rng_state()
            expected, after = buffer.sample(), torch.get_rng_state()
            torch.set_rng_state(state)
            got = sampler.sample(buffer)  # a new buffer rebinds the columns
            assert set(got.keys(True, True)) == set(expected.keys(True, True))
            assert all(torch.equal(got[k], expected[k]) for k in expected.keys(True, True))
            assert torch.equal(torch.get_rng_state(), after)
    other = TensorDictReplayBuffer(storage=LazyTensorStorage(100), sampler=SamplerWithoutReplacement(), batch_size=B)
    other.extend(TensorDict(observation=torch.arange(100.0)[:, None], batch_size=[100]))
    assert not ReplaySampler.fast_path(other)
    assert len(set(sampler.sample(other)["observation"].squeeze(-1).tolist())) == B  # through other.sample()


def test_fused_adam_step_is_each_optimisers_step(tmp_path):
    from racer.training.update import fused_adam_step

    runs = []
    for one_call in (False, True):
        _, optimisers, _, _ = learner_setup("sac", tmp_path / str(one_call), fused=True)
        opts = list(optimisers.values())
        params = [p for o in opts for g in o.param_groups for p in g["params"]]
        g = torch.Generator().manual_seed(3)
        for i in range(3):
            for p in params:
                p.grad = torch.randn(p.shape, generator=g)
            if i == 0:
                assert not fused_adam_step(opts)  # no state yet: Adam initialises it
            if not (one_call and fused_adam_step(opts)):
                for o in opts:
                    o.step()
        runs.append([p.detach().clone() for p in params])
    assert all(torch.equal(a, b) for a, b in zip(*runs))
    _, plain, _, _ = learner_setup("sac", tmp_path / "plain")
    assert not fused_adam_step(list(plain.values()))  # not fused: left to Adam


@pytest.mark.parametrize("kind", ["sac", "residual"])
def test_compiled_update_agrees_with_eager(tmp_path, kind):
    """compile=True (inductor on the CPU, tens of seconds): the same numbers to float rounding; the residual's
    anchor switching off (beta reaching 0 at step 10) is traced again, not baked in; a second compiled sac run
    from the same seed repeats the first bit for bit (a seeded run of the presets, which compile, is reproducible)."""
    from racer.training.update import SACUpdate

    runs = {}
    for compile in (False, True, "again") if kind == "sac" else (False, True):  # the repeat: once is enough
        loss, optimisers, updater, buffer = learner_setup(kind, tmp_path / str(compile), fused=True)
        learner = SACUpdate(loss, optimisers, updater, B, compile=bool(compile))
        demo = torch.randn(64, 32, generator=torch.Generator().manual_seed(9)) if kind == "residual" else None
        torch.manual_seed(1)
        outs = []
        for i in range(6):
            if demo is not None:
                loss.set_step(3 * i)  # 0 .. 15: beta 100 -> 0 at 10
            outs.append({k: v.detach().clone() for k, v in learner(buffer, demo).items()})
        runs[compile] = (outs, loss.state_dict())
    (eager, state_e), (compiled, state_c) = runs[False], runs[True]
    if kind == "sac":
        again, state_a = runs["again"]
        assert all(torch.equal(a[k], b[k]) for a, b in zip(compiled, again) for k in a)
        assert all(torch.equal(state_c[k], state_a[k]) for k in state_c)
    for a, b in zip(eager, compiled):
        assert a.keys() == b.keys() and all(torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-5) for k in a)
    # Adam moves a weight by up to lr (3e-4) a step whatever the gradient's size: a gradient within rounding of 0
    # can move it either way, so the weights agree to a fraction of lr (most to 1e-7)
    assert all(torch.allclose(state_e[k], state_c[k], rtol=0, atol=1e-4) for k in state_e)
    if kind == "residual":
        assert [o["beta_bc"].item() for o in compiled] == pytest.approx([100.0, 70.0, 40.0, 10.0, 0.0, 0.0])
        assert compiled[-1]["loss_anchor"].item() == 0.0 and compiled[1]["loss_anchor"].item() > 0


def test_compiled_update_without_a_cxx_compiler_goes_on_eagerly(tmp_path):
    import torch._inductor.config as inductor_config

    from racer.training.update import SACUpdate

    torch._dynamo.reset()  # no trace of an earlier test to reuse
    loss, optimisers, updater, buffer = learner_setup("sac", tmp_path, fused=True)
    learner = SACUpdate(loss, optimisers, updater, B, compile=True)
    with inductor_config.patch({"cpp.cxx": ("/nonexistent/g++",), "force_disable_caches": True}):
        with pytest.warns(UserWarning, match="torch.compile failed, the learner goes on uncompiled"):
            out = learner(buffer)
        learner(buffer)
    assert not learner.compiled and torch.isfinite(out["loss_qvalue"])
    torch._dynamo.reset()


def test_a_residual_run_s_policy_is_one_student_checkpoint(tmp_path):
    """residual_student: base + delta * tanh(mu(s)) of a residual actor as one Student, saved and loaded as
    racer.student/2, acting as the actor's deterministic action (clamped to [-1, 1] as the aids clamp it)."""
    torch.manual_seed(0)
    base = Student(ObservationLayout(preview=(25.0, 50.0)), aids={"tcs_sigma0": 9.0})
    actor = make_residual_actor(student_base(base), obs_dim=base.obs_dim, delta=(0.15, 0.5))
    for p in actor.parameters():
        if p.requires_grad:  # the residual's own weights (the base is frozen)
            p.data.normal_(0.0, 0.3)
    obs = torch.randn(64, base.obs_dim) * 3
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = actor(TensorDict(observation=obs, batch_size=[64]))["action"].clamp(-1.0, 1.0)
    student = residual_student(actor, (0.15, 0.5))
    student.save(tmp_path / "driver.pt")
    assert torch.load(tmp_path / "driver.pt", weights_only=True)["format"] == "racer.student/2"
    loaded = Student.load(tmp_path / "driver.pt")
    with torch.no_grad():
        torch.testing.assert_close(loaded(obs), expected)
        assert (loaded(obs) - base(obs)).abs().max() > 0.05  # the residual moves the base's action
    assert loaded.observation == base.observation and loaded.aids == {"tcs_sigma0": 9.0}
    with pytest.raises(ValueError, match="residual head, which is not widened"):
        loaded.to_stage2()


def test_a_branched_student_drives_the_head_of_the_decision_it_rates_highest(tmp_path):
    """Student(branched=True): three decision logits and three actions; forward is the action of the argmax, for
    a batch and for one state, and a saved student loads branched with the same outputs."""
    torch.manual_seed(0)
    student = Student(ObservationLayout(2), branched=True).eval()
    obs = torch.randn(64, 68)
    logits, actions = student.heads(obs)
    assert logits.shape == (64, 3) and actions.shape == (64, 3, 2)
    chosen = actions[torch.arange(64), logits.argmax(-1)]
    assert torch.equal(student(obs), chosen)
    assert torch.allclose(student(obs[5]), chosen[5], atol=1e-6)  # one state (batched matmul rounds apart)
    assert len(set(logits.argmax(-1).tolist())) > 1  # the batch reaches more than one head
    action, side = student.decide(obs)
    assert torch.equal(action, chosen) and torch.equal(side, logits.argmax(-1) - 1)  # +1 left, -1 right, 0 none
    assert torch.equal(Student().decide(torch.zeros(4, 32))[1], torch.zeros(4, dtype=torch.int64))
    student.save(tmp_path / "branched.pt")
    loaded = Student.load(tmp_path / "branched.pt")
    assert loaded.branched and torch.equal(loaded(obs), student(obs))
    with pytest.raises(ValueError, match="one action head"):
        Student().heads(torch.zeros(32))


def test_the_pass_decision_loss_hand_computed_and_its_refusals():
    """pass_weight: the label's head is regressed (Eq. 7) and the decision's cross-entropy is added, weighted as
    near other cars; a one-head student, a branched one without a weight and a batch without decisions are
    refused, naming the fix."""
    torch.manual_seed(0)
    student = Student(ObservationLayout(2), branched=True)
    obs = torch.ones(3, 68)
    obs[0, 50] = 5.0 / 200.0  # a car 5 m away (linear sectors): closeness 0.75
    target = torch.tensor([[0.5, 0.2], [0.0, 0.4], [-0.2, -1.0]])
    side = torch.tensor([1, 0, -1])
    td = TensorDict(observation=obs, action=target, expert_pass=side, batch_size=[3])
    loss = DAggerLoss(student, None, steer_noise=0.0, traffic_weight=2.0, pass_weight=0.5)
    logits, actions = student.heads(obs)
    near = torch.tensor([1 + 2 * 0.75, 1.0, 1.0])
    mine = actions[torch.arange(3), side + 1]
    expected = ((1 + 4 * target[:, 0].abs()) * near * (mine - target).pow(2).sum(-1)
                + 0.5 * near * torch.nn.functional.cross_entropy(logits, side + 1, reduction="none")).mean()
    assert loss(td)["loss_dagger"].item() == pytest.approx(expected.item(), rel=1e-6)
    with pytest.raises(ValueError, match="one action head.*pass_weight=0"):
        DAggerLoss(Student(ObservationLayout(2)), None, pass_weight=1.0)
    with pytest.raises(ValueError, match="pass_weight > 0"):
        DAggerLoss(student, None)
    with pytest.raises(KeyError, match="expert_pass"):
        loss(td.exclude("expert_pass"))
    from racer.losses.config import ImitationConfig

    with pytest.raises(ValueError, match="pass_weight=-1.0"):
        ImitationConfig(name="dagger", pass_weight=-1.0)


def test_a_branched_student_learns_which_head_the_decisions_pick():
    """Decisions that follow from the state (a car ahead left of the line: pass right, and so on), each with its
    own steer: a few hundred steps of the loss and the student picks the decision's head and its steer."""
    torch.manual_seed(0)
    student = Student(ObservationLayout(2), branched=True)
    side = torch.randint(-1, 2, (512,))
    obs = torch.randn(512, 68) * 0.1
    obs[:, 0] = side.float()  # the decision is readable from the state
    target = torch.stack([0.4 * side.float(), torch.full((512,), 0.5)], -1)
    data = TensorDict(observation=obs, action=target, expert_pass=side, batch_size=[512])
    loss = DAggerLoss(student, None, steer_noise=0.0, pass_weight=1.0)
    opt = torch.optim.Adam(student.parameters(), lr=1e-3)
    for _ in range(300):
        opt.zero_grad()
        loss(data)["loss_dagger"].backward()
        opt.step()
    student.eval()
    with torch.no_grad():
        logits, _ = student.heads(obs)
        assert torch.equal(logits.argmax(-1), side + 1)
        assert (student(obs) - target).abs().max().item() < 0.1
