"""racer.explain: attributions on networks whose answer is known, the beam deviance by hand, and
``python -m racer.explain`` on real TORCS."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from racer.explain import action_function, attribute, beam_weights, reference_angles, weighted_deviance
from racer.models import Student, StudentPolicy
from racer.models.ppo import make_ppo_actor
from racer.transforms.observation import ObservationLayout


def _linear(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Linear(32, 2)


def test_integrated_gradients_of_a_linear_policy_are_weight_times_input_minus_baseline():
    f = _linear()
    x = torch.randn(7, 32)
    for c in (0, 1):
        np.testing.assert_allclose(attribute(f, x, c).numpy(), (f.weight[c] * x).detach().numpy(), rtol=1e-4, atol=1e-6)
        base = torch.full((32,), 0.5)
        got = attribute(f, x, c, baseline=base).numpy()
        np.testing.assert_allclose(got, (f.weight[c] * (x - base)).detach().numpy(), rtol=1e-4, atol=1e-6)


def test_saliency_of_a_linear_policy_is_its_weight():
    f = _linear()
    got = attribute(f, torch.randn(5, 32), 1, method="saliency")
    np.testing.assert_allclose(got.numpy(), f.weight[1].detach().expand(5, 32).numpy(), rtol=1e-6)
    with pytest.raises(ValueError, match="choose one of"):
        attribute(f, torch.randn(5, 32), 0, method="gradcam")
    with pytest.raises(ValueError, match="component=2"):
        attribute(f, torch.randn(5, 32), 2)


def test_integrated_gradients_are_complete_on_a_student():
    """The attributions of a nonlinear network sum to f(x) - f(baseline) (Captum's completeness)."""
    torch.manual_seed(1)
    student = Student()
    f = action_function(StudentPolicy(student))
    x = torch.rand(4, 32)
    attr = attribute(f, x, 0, n_steps=200)
    want = (student(x) - student(torch.zeros_like(x)))[:, 0].detach()
    np.testing.assert_allclose(attr.sum(1).numpy(), want.numpy(), atol=1e-2)


def test_action_function_of_a_ppo_actor_is_its_deterministic_action():
    actor = make_ppo_actor(32, 2, "beta", (16,))
    x = torch.randn(3, 32)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = actor(TensorDict(observation=x, batch_size=[3]))["action"]
    torch.testing.assert_close(action_function(actor)(x).detach(), want)
    assert attribute(action_function(actor), x, 0).shape == (3, 32)


def test_beam_weights_reference_and_deviance_by_hand():
    attr = np.zeros((3, 32))
    attr[0, 8] = -2.0  # all on the -5 degree beam
    attr[1, [9, 11]] = [1.0, 3.0]  # 0 and +10 degrees, weights 1/4 and 3/4
    w = beam_weights(attr)
    assert np.allclose(w[:2].sum(1), 1.0) and np.isnan(w[2]).all()
    track = np.full((3, 19), 30.0)
    track[0, 13] = 150.0  # +20 degrees is the longest beam
    track[1, 9] = 150.0  # straight ahead
    ref = reference_angles(track)
    assert ref[0] == 20.0 and ref[1] == 0.0 and ref[2] == 0.0  # a tie: the beam nearest straight ahead
    dev = weighted_deviance(w, ref)
    assert dev[0] == pytest.approx(25.0) and dev[1] == pytest.approx(0.25 * 0 + 0.75 * 10) and np.isnan(dev[2])
    assert ObservationLayout().names()[8] == "track[-5]" and ObservationLayout().names()[31] == "prev_steer"


@pytest.mark.torcs
def test_explain_writes_attributions_deviance_and_plots(tmp_path, port):
    ckpt = tmp_path / "student.pt"
    torch.manual_seed(0)
    Student().save(ckpt)
    out = tmp_path / "explain"
    cmd = [sys.executable, "-m", "racer.explain", f"hydra.run.dir={out}", f"env.port={port}", "policy=checkpoint",
           f"checkpoint={ckpt}", "max_ticks=150", "n_steps=64", f"planner.cache={tmp_path / 'tracks'}", "frame=10"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == 150 and summary["method"] == "integrated_gradients" and summary["deviance"]["frames"] > 0
    rows = list(csv.DictReader((out / "attributions.csv").open()))
    assert len(rows) == 150 and set(ObservationLayout().names()) <= set(rows[0])
    # integrated gradients from the zero baseline: each row's attributions add up to its action minus f(0)
    f0 = Student.load(ckpt)(torch.zeros(1, 32))[0, 0].item()
    total = sum(float(rows[50][n]) for n in ObservationLayout().names())
    assert total == pytest.approx(float(rows[50]["action"]) - f0, abs=0.05)
    assert len(list(csv.DictReader((out / "deviance.csv").open()))) == 150
    for name in ("beams.png", "frame.png", "deviance.png"):
        assert (out / name).stat().st_size > 1000
    bad = subprocess.run([*cmd[:4], "policy=teacher"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "attributions need a network" in bad.stderr


def test_action_function_of_a_sac_actor_is_tanh_of_its_mean():
    from racer.models.actor_critic import make_actor

    actor = make_actor(32, (16, 16))
    x = torch.randn(4, 32)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = actor(TensorDict(observation=x, batch_size=[4]))["action"]
    got = action_function(actor)(x).detach()
    torch.testing.assert_close(got, want)
    assert got.abs().max() < 1.0 and attribute(action_function(actor), x, 1, method="saliency").abs().sum() > 0
