"""Conditional students (racer.models.conditional): each routes the command as its seed specifies, the speed head
trains, checkpoints and mirror images keep the command, and a bad configuration is named (no TORCS)."""

import pytest
import torch
from tensordict import TensorDict

from racer.losses import DAggerLoss
from racer.models import Student
from racer.transforms.command import COMMANDS
from racer.transforms.mirror import mirror_observation
from racer.transforms.observation import ObservationLayout
from racer.training.resolve import compose_settings

LAYOUT = ObservationLayout(commands=True)  # Table 1's 32 values, then the command's 3


def _batch(command: int, n: int = 16, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, LAYOUT.size, generator=g)
    obs[:, -3:] = 0.0
    obs[:, 32 + command] = 1.0
    return obs


def test_a_branched_students_gradient_reaches_only_the_commanded_head():
    student = Student(LAYOUT, conditional="branched")
    keep_left = COMMANDS.index("keep_left")
    student(_batch(keep_left)).pow(2).sum().backward()
    for i, branch in enumerate(student.net.branches):
        grads = torch.cat([p.grad.flatten() for p in branch.parameters()])
        assert (grads.abs().sum() > 0) == (i == keep_left), i
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in student.net.trunk.parameters())
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in student.net.speed_head.parameters())
    obs = _batch(keep_left)  # the action is the commanded head's
    heads = student.net.heads(obs)
    assert torch.allclose(student(obs), torch.tanh(heads[:, keep_left]))


def test_early_injection_feeds_the_command_to_the_first_layer_and_late_injection_after_the_trunk():
    a, b = _batch(0), _batch(2)  # the same states under two commands
    early = Student(LAYOUT, conditional="early")
    assert not torch.allclose(early.net.features(a), early.net.features(b))  # the trunk reads the command
    late = Student(LAYOUT, conditional="late")
    assert torch.equal(late.net.features(a), late.net.features(b))  # the trunk does not ...
    assert not torch.allclose(late(a), late(b))  # ... the head does
    assert late.net.trunk[0].in_features == 32 and early.net.trunk[0].in_features == 35
    assert late.net.head[0].in_features == late.hidden[-1] + 3


@pytest.mark.parametrize("kind", ["branched", "early", "late"])
def test_the_speed_head_learns_the_speed_of_a_hand_made_batch(kind):
    torch.manual_seed(0)
    student = Student(LAYOUT, conditional=kind)
    obs = _batch(1, n=256, seed=1)
    obs[:, 19] = torch.linspace(0.0, 0.9, 256)  # speedX / 300
    data = TensorDict(observation=obs, action=torch.zeros(256, 2), batch_size=[256])
    loss = DAggerLoss(student, expert=None, steer_noise=0.0, speed_weight=0.5)
    before = (student.speed(obs) - obs[:, 19]).abs().mean().item()
    opt = torch.optim.Adam(student.parameters(), lr=3e-3)
    for _ in range(300):
        opt.zero_grad()
        loss(data.clone())["loss_dagger"].backward()
        opt.step()
    after = (student.speed(obs) - obs[:, 19]).abs().mean().item()
    assert after < before / 4, (before, after)


def test_a_conditional_student_survives_its_checkpoint_and_its_mirror_image(tmp_path):
    student = Student(LAYOUT, conditional="late")
    student.save(tmp_path / "s.pt")
    back = Student.load(tmp_path / "s.pt")
    assert back.conditional == "late" and back.observation == LAYOUT
    obs = _batch(1, n=4)
    assert torch.equal(back(obs), student(obs)) and torch.equal(back.speed(obs), student.speed(obs))
    mirrored = mirror_observation(obs, LAYOUT)
    assert mirrored[:, -3:].argmax(-1).tolist() == [COMMANDS.index("keep_right")] * 4  # left becomes right
    with pytest.raises(ValueError, match="transforms.commands=true"):
        Student(ObservationLayout(), conditional="branched")
    with pytest.raises(ValueError, match="no speed head"):
        DAggerLoss(Student(LAYOUT), expert=None, speed_weight=0.05)


_settings = compose_settings


def test_the_model_group_picks_a_conditional_student_and_names_a_bad_combination():
    s = _settings("+exp=dagger_cil")
    assert s.model.conditional == "branched" and s.transforms.observation.commands
    assert _settings("+exp=dagger_cil", "model=cil_late").model.conditional == "late"
    with pytest.raises(ValueError, match="set transforms.commands=true"):
        _settings("+exp=dagger", "model=cil_late", "expert=planner")
    with pytest.raises(ValueError, match="set expert=planner"):
        _settings("+exp=dagger_cil", "expert=teacher")
    with pytest.raises(ValueError, match="distilled students"):
        _settings("+exp=sac", "model=cil_early", "transforms.commands=true")
