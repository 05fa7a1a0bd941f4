"""SMILe's mixture and DART's and seed 000's perturbations of the expert, on hand-made numbers (no TORCS)."""

import random

import pytest
import torch
from tensordict import TensorDict

from racer.losses.config import ImitationConfig
from racer.models import Mixture, MixturePolicy, Student, load_policy, smile_weights
from racer.training.perturb import FittedNoise, SteerNoise, TriangularSteer, fit_covariance


def test_smile_weights_follow_seed_000s_eq_4():
    """w_expert = (1 - a)^n and student j of n weighs a (1 - a)^(n - j): the newest a, each older (1 - a) times
    the next; without the expert, the students' weights renormalised."""
    a = 0.2
    assert smile_weights(0, a) == [1.0]
    assert smile_weights(1, a) == pytest.approx([0.8, 0.2])
    assert smile_weights(3, a) == pytest.approx([0.8**3, 0.2 * 0.8**2, 0.2 * 0.8, 0.2])
    assert sum(smile_weights(7, a)) == pytest.approx(1.0)
    alone = smile_weights(3, a, expert=False)
    assert alone == pytest.approx([w / (1 - 0.8**3) for w in (0.2 * 0.8**2, 0.2 * 0.8, 0.2)])
    # the recursion pi_n = (1 - a) pi_{n-1} + a pi^_n gives the same weights
    w = [1.0]
    for _ in range(4):
        w = [x * (1 - a) for x in w] + [a]
    assert smile_weights(4, a) == pytest.approx(w)
    with pytest.raises(ValueError, match="alpha=0"):
        smile_weights(2, 0.0)
    with pytest.raises(ValueError, match="n >= 1"):
        smile_weights(0, a, expert=False)


def _student(bias: float) -> Student:
    s = Student()
    with torch.no_grad():
        for p in s.parameters():
            p.zero_()
        s.net[-1].bias.fill_(bias)  # acts atanh-free: tanh(bias) on both actions, whatever it reads
    return s.eval()


def test_a_mixture_draws_its_members_by_weight_and_survives_its_checkpoint(tmp_path):
    mixture = Mixture([_student(0.5), _student(-0.5)], [0.25, 0.75])
    policy = MixturePolicy(mixture)
    torch.manual_seed(0)
    td = TensorDict(observation=torch.zeros(32))
    steers = [float(policy(td.clone())["action"][0]) for _ in range(4000)]
    share = sum(s > 0 for s in steers) / len(steers)
    assert share == pytest.approx(0.25, abs=0.03)
    assert {round(s, 4) for s in steers} == {round(float(torch.tanh(torch.tensor(0.5))), 4),
                                              round(float(torch.tanh(torch.tensor(-0.5))), 4)}  # fmt: skip
    mixture.save(tmp_path / "student.pt")
    back = load_policy(tmp_path / "student.pt")
    assert isinstance(back, MixturePolicy) and back.mixture.weights.tolist() == [0.25, 0.75]
    x = torch.randn(5, 32)
    for a, b in zip(mixture.members, back.mixture.members):
        assert torch.equal(a(x), b(x))
    with pytest.raises(ValueError, match="mixture of students"):
        Student.load(tmp_path / "student.pt")  # one student is what a residual base needs
    with pytest.raises(ValueError, match="sum to 1"):
        Mixture([_student(0.0)], [0.5])


def test_dart_fits_the_covariance_of_the_learners_errors():
    """Hand-made: the learner is off by (+0.1, 0) on two states and (-0.1, +0.2) on the other two."""
    expert = torch.tensor([[0.0, 0.5], [0.2, -0.1], [-0.3, 0.4], [0.1, 0.0]])
    errors = torch.tensor([[0.1, 0.0], [0.1, 0.0], [-0.1, 0.2], [-0.1, 0.2]])
    cov = fit_covariance(expert + errors, expert)
    assert torch.allclose(cov, torch.tensor([[0.01, -0.01], [-0.01, 0.02]]), atol=1e-7)  # the mean of e e^T
    with pytest.raises(ValueError, match="same states"):
        fit_covariance(expert, expert[:3])


def test_fitted_noise_has_its_covariance_and_holds_its_draws():
    cov = torch.tensor([[0.01, 0.004], [0.004, 0.02]])
    noise = FittedNoise(cov, hold=1, seed=3)
    draws = torch.stack([noise(torch.zeros(2), t) for t in range(40_000)])
    assert torch.allclose(torch.cov(draws.T), cov, atol=1.5e-3)
    held = FittedNoise(cov, hold=5, seed=3)
    seq = torch.stack([held(torch.zeros(2), t) for t in range(20)])
    assert all(torch.equal(seq[i], seq[i - i % 5]) for i in range(20)) and not torch.equal(seq[0], seq[5])
    assert torch.equal(FittedNoise(torch.zeros(2, 2))(torch.tensor([0.3, -0.2]), 0), torch.tensor([0.3, -0.2]))
    assert FittedNoise(cov * 400, seed=1)(torch.ones(2), 0).abs().max() <= 1.0  # clamped to the action's range
    with pytest.raises(ValueError, match="positive semi-definite"):
        FittedNoise(torch.tensor([[0.01, 0.0], [0.0, -0.01]]))


def test_triangular_perturbations_rise_and_fall_on_the_steer_alone():
    tri = TriangularSteer(0.4, ticks=10, every=1, seed=0)  # every=1: a new one starts as soon as one ends
    base = torch.tensor([0.1, 0.5])
    out = torch.stack([tri(base, t) for t in range(11)])
    offsets = out[:, 0] - 0.1
    assert (out[:, 1] == 0.5).all()  # accel-brake untouched
    peak = float(offsets[5])
    assert 0.2 <= abs(peak) <= 0.4  # in [amplitude / 2, amplitude]
    assert offsets.tolist() == pytest.approx([peak * (1 - abs(k - 5) / 5) for k in range(11)], abs=1e-6)
    rare = TriangularSteer(0.4, ticks=10, every=100, seed=1)
    busy = sum(bool(rare(base, t)[0] != 0.1) for t in range(20_000))
    assert 0.04 < busy / 20_000 < 0.15  # about 10 of every 110 ticks perturbed (its ends are 0)
    with pytest.raises(ValueError, match="amplitude"):
        TriangularSteer(0.0)


def test_steer_noise_draws_from_pythons_random_as_the_run_seeds_it():
    def run():
        random.seed(5)
        noise = SteerNoise(0.1, hold=2)
        return [float(noise(torch.zeros(2), t)[0]) for t in range(4)]

    a = run()
    assert a == run() and a[0] == a[1] and a[2] == a[3] and a[0] != a[2]


def test_bad_imitation_family_settings_name_the_value():
    with pytest.raises(ValueError, match="loss.smile_alpha=1.5"):
        ImitationConfig(name="smile", smile_alpha=1.5)
    with pytest.raises(ValueError, match="loss.triangular=3"):
        ImitationConfig(triangular=3.0)
    with pytest.raises(ValueError, match="loss.triangular_ticks=1"):
        ImitationConfig(triangular=0.3, triangular_ticks=1)
