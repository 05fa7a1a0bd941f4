"""The camera student (racer.models.CameraStudent): its network, checkpoint, loss and settings without TORCS, and
+exp=dagger_camera on real TORCS under Xvfb (the frames stored, the student trained on them, raced by
racer.evaluate and explained by Grad-CAM on its frames)."""

import json
import subprocess
import sys

import pytest
import torch
from tensordict import TensorDict

from racer.envs.torcs.camera import CameraConfig
from racer.losses import BCLoss, DAggerLoss
from racer.models import CameraStudent, Student, load_policy
from racer.models.conditional import SPEED_INDEX

from test_presets import settings

CAMERA = CameraConfig(width=24, height=30, view="chase_high")


def _batch(n=6, camera=CAMERA, seed=0):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(observation=torch.rand(n, 32, generator=g), action=torch.rand(n, 2, generator=g) * 2 - 1,
                    batch_size=[n])  # fmt: skip
    td["camera", "rgb"] = torch.randint(0, 256, (n, camera.height, camera.width, 3), generator=g, dtype=torch.uint8)
    if camera.depth:
        td["camera", "depth"] = torch.rand(n, camera.height, camera.width, 1, generator=g)
    return td


@pytest.mark.parametrize("vector", ["speed", "observation", "none"])
@pytest.mark.parametrize("depth", [False, True])
def test_a_camera_student_reads_its_frames_and_the_vector_it_names(vector, depth):
    camera = CameraConfig(**{**CAMERA.__dict__, "depth": depth})
    student = CameraStudent(camera, vector).eval()
    td = _batch(camera=camera)
    keys = student.in_keys
    assert keys == ["observation", ("camera", "rgb")] + ([("camera", "depth")] if depth else [])
    action = student(*(td[k] for k in keys))
    assert action.shape == (6, 2) and action.abs().max() <= 1.0
    # any leading batch dims: a (2, 3) batch gives the same actions as the flat 6
    assert torch.allclose(student(*(td[k].unflatten(0, (2, 3)) for k in keys)).flatten(0, 1), action, atol=1e-6)
    # what it reads: the frame always; the speed (index 19), the whole vector or nothing of the observation
    other = td.clone()
    other["observation"][:, SPEED_INDEX] += 1.0
    moved = student(*(other[k] for k in keys))
    assert torch.allclose(moved, action) == (vector == "none")
    other = td.clone()
    other["observation"][:, 0] += 1.0  # not the speed
    assert torch.allclose(student(*(other[k] for k in keys)), action) == (vector != "observation")
    other = td.clone()
    other["camera", "rgb"] = 255 - other["camera", "rgb"]
    assert not torch.allclose(student(*(other[k] for k in keys)), action)


def test_frames_of_another_size_or_without_the_depth_it_learnt_from_are_refused():
    student = CameraStudent(CAMERA)
    td = _batch(camera=CameraConfig(width=30, height=30))
    with pytest.raises(ValueError, match="learnt from 24x30 frames"):
        student(td["observation"], td["camera", "rgb"])
    rgbd = CameraStudent(CameraConfig(**{**CAMERA.__dict__, "depth": True}))
    with pytest.raises(ValueError, match="env.camera.depth=true"):
        rgbd(td["observation"], _batch()["camera", "rgb"])
    with pytest.raises(ValueError, match="model.camera_vector='lidar'"):
        CameraStudent(CAMERA, "lidar")


def test_a_camera_checkpoint_round_trips_through_load_policy_and_is_no_residual_base(tmp_path):
    student = CameraStudent(CAMERA, "observation", aids={"abs_enabled": False}).eval()
    path = tmp_path / "student.pt"
    student.save(path)
    policy = load_policy(path)
    assert policy.camera == CAMERA and policy.model.vector == "observation" and policy.aids.abs_enabled is False
    td = _batch()
    expected = student(td["observation"], td["camera", "rgb"])
    assert torch.equal(policy(td.exclude("action"))["action"], expected)
    with pytest.raises(ValueError, match="is a camera student"):
        Student.load(path)
    payload = torch.load(path, weights_only=True)
    payload["camera"]["view"] = "drone"
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="damaged or not a racer camera student"):
        load_policy(tmp_path / "bad.pt")


def test_the_losses_regress_a_camera_students_action_on_its_frames():
    """Eq. 7 by hand on the camera student's output, the same from BCLoss and DAggerLoss; a step lowers it."""
    torch.manual_seed(0)
    student = CameraStudent(CAMERA)
    td = _batch(16)
    bc, dagger = BCLoss(student, steer_noise=0.0), DAggerLoss(student, expert=None, steer_noise=0.0)
    with torch.no_grad():
        out = student(td["observation"], td["camera", "rgb"])
    target = td["action"]
    by_hand = ((1 + 4 * target[:, 0].abs()) * (out - target).pow(2).sum(-1)).mean()
    assert torch.allclose(bc(td)["loss_bc"], by_hand, atol=1e-6)
    assert torch.allclose(dagger(td)["loss_dagger"], by_hand, atol=1e-6)
    opt = torch.optim.Adam(student.parameters(), lr=1e-3)
    for _ in range(20):
        opt.zero_grad()
        dagger(td)["loss_dagger"].backward()
        opt.step()
    assert dagger(td)["loss_dagger"] < 0.5 * by_hand
    assert student.encoder.last_conv.weight.grad.abs().sum() > 0  # the CNN learns, not only the speed branch


def test_a_mirrored_state_flips_its_frames_left_to_right_and_negates_the_steer():
    from racer.transforms.mirror import mirror_labels
    from racer.transforms.observation import ObservationLayout

    td = _batch(camera=CameraConfig(**{**CAMERA.__dict__, "depth": True}))
    mirrored = mirror_labels(td, ObservationLayout(lap_clock=False))
    for key in (("camera", "rgb"), ("camera", "depth")):
        assert torch.equal(mirrored[key][:, :, 0], td[key][:, :, -1])  # the left column is the right one
        assert torch.equal(mirrored[key].flip(-2), td[key])
    assert torch.equal(mirrored["action"], td["action"] * torch.tensor([-1.0, 1.0]))
    assert settings("+exp=dagger_camera").loss.mirror  # the preset trains on both


@pytest.mark.parametrize("depth", [False, True])
def test_grad_cam_of_a_camera_student_is_its_hand_computed_map_with_each_frames_own_observation(depth):
    from racer.explain.camera import grad_cam, image_function, policy_frames
    from racer.models.student import StudentPolicy

    torch.manual_seed(0)
    camera = CameraConfig(**{**CAMERA.__dict__, "depth": depth})
    policy = StudentPolicy(CameraStudent(camera, "observation"))
    td = _batch(n=5, camera=camera)
    f, layer, rgb = image_function(policy)
    frames = torch.stack([policy_frames(policy, td[i]) for i in range(5)])
    assert frames.shape == (5, 4 if depth else 3, 30, 24) and rgb == slice(0, 3)
    assert torch.equal(frames[:, rgb], td["camera", "rgb"].movedim(-1, 1).float() / 255)
    assert torch.allclose(f(frames, td["observation"]), policy.model(*(td[k] for k in policy.model.in_keys)))
    maps = grad_cam(f, layer, frames, component=0, batch_size=2, context=td["observation"])  # chunks of 2, 2, 1
    acts = []  # by hand: the last convolution's activations and the steer's gradient on them, frame by frame
    hook = layer.register_forward_hook(lambda module, inputs, out: acts.append(out))
    try:
        steer = f(frames, td["observation"])[:, 0].sum()  # each frame's steer depends on its own activations only
    finally:
        hook.remove()
    (grad,) = torch.autograd.grad(steer, acts[0])
    a, alpha = acts[0].detach(), grad.mean(dim=(-2, -1), keepdim=True)
    hand = torch.relu((alpha * a).sum(1, keepdim=True)).detach()
    hand = torch.nn.functional.interpolate(hand, size=(30, 24), mode="bilinear", align_corners=False)[:, 0]
    torch.testing.assert_close(maps, hand)
    assert maps.amax() > 0  # not ReLU's zeros everywhere
    other = grad_cam(f, layer, frames, context=td["observation"].flip(0))  # another frame's observation
    assert not torch.allclose(other, maps)
    with pytest.raises(ValueError, match="context holds 4 rows for 5 images"):
        grad_cam(f, layer, frames, context=td["observation"][:4])


def test_input_reliance_moves_only_with_what_a_policy_reads():
    from racer.explain.camera import image_function, input_reliance, policy_frames
    from racer.models.student import StudentPolicy

    torch.manual_seed(0)
    td = _batch(n=8)
    for vector in ("none", "observation"):
        policy = StudentPolicy(CameraStudent(CAMERA, vector))
        f, _, _ = image_function(policy)
        frames = torch.stack([policy_frames(policy, td[i]) for i in range(8)])
        r = input_reliance(f, frames, td["observation"], batch_size=3)
        assert r["frames"] > 0 and r["spread"] > 0
        assert (r["vector"] == 0.0) == (vector == "none")  # a student of the frames alone ignores the vector
    r = input_reliance(lambda x, c: c[:, :1] * 2, frames, td["observation"])  # reads the vector only
    assert r["frames"] == 0.0 and r["vector"] > 0


@pytest.mark.parametrize("overrides, message", [
    (("+exp=dagger", "model=camera"), "give env.camera"),
    (("+exp=smile", "model=camera", "env.camera={width:32,height:32}"), "train it with loss ('bc', 'dagger'"),
    (("+exp=sac", "model=camera", "env.camera={width:32,height:32}"), "is a distilled student"),
    (("+exp=dagger_camera", "transforms.image=true"), "leave transforms.image=false"),
    (("+exp=dagger_camera", "model.camera_vector=lidar"), "model.camera_vector='lidar'"),
    (("+exp=dagger_camera", "env.camera.width=20"), "needs each side >= 22"),
    (("+exp=dagger_camera", "model.conditional=late", "transforms.commands=true"), "not both"),
])  # fmt: skip
def test_camera_student_settings_are_refused_by_name(overrides, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        settings(*overrides)


@pytest.mark.torcs
def test_the_dagger_camera_preset_stores_frames_trains_on_them_and_evaluate_and_explain_render_them(tmp_path, port):
    from test_ppo import train

    run = tmp_path / "dagger_camera"
    train(run, port, "+exp=dagger_camera", "race.track=corkscrew", "env.camera.width=32", "env.camera.height=32",
          "loss.demo_steps=300", "loss.iterations=1", "loss.steps_per_iter=200", "loss.epochs=2",
          "eval_max_ticks=200", "practice=1", "threads=1", timeout=900)  # fmt: skip
    from racer.atomic import verify_dir

    verify_dir(run / "dataset")
    data = TensorDict.load_memmap(run / "dataset")
    assert data["camera", "rgb"].shape == (500, 32, 32, 3) and data["camera", "rgb"].dtype == torch.uint8
    assert len({bytes(data["camera", "rgb"][i].numpy()) for i in range(0, 300, 50)}) == 6  # the car moved
    stages = (run / "distill.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in stages[1:]] == ["bc", "dagger 1"]
    policy = load_policy(run / "student.pt")
    assert policy.camera == CameraConfig(width=32, height=32, view="chase_high")
    out = tmp_path / "eval"
    proc = subprocess.run([sys.executable, "-m", "racer.evaluate", f"hydra.run.dir={out}", f"env.port={port}",
                           "env.timeout_us=0", "env.termination.max_ticks=100", "telemetry.plots=false",
                           "policy=checkpoint", f"checkpoint={run / 'student.pt'}"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    # it drove on frames it rendered (a camera student without its frames raises): off the grid at least
    assert summary["policy"] == f"checkpoint {run / 'student.pt'}" and summary["top_speed"] > 5.0, summary
    out = tmp_path / "explain"
    explained = subprocess.run([sys.executable, "-m", "racer.explain", f"hydra.run.dir={out}", f"env.port={port}",
                                "policy=checkpoint", f"checkpoint={run / 'student.pt'}", "max_ticks=60", "strip=4"],
                               capture_output=True, text=True, timeout=300)  # fmt: skip
    assert explained.returncode == 0, explained.stdout[-2000:] + explained.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())  # Grad-CAM on the frames it rendered for the student
    assert summary["method"] == "grad_cam" and summary["ticks"] == 60 and len(summary["strip_ticks"]) == 4
    assert set(summary["reliance"]) == {"frames", "vector", "spread"} and summary["reliance"]["frames"] > 0
    assert len((out / "gradcam.csv").read_text().splitlines()) == 61 and (out / "gradcam.png").stat().st_size > 1000


def test_a_command_lines_camera_node_becomes_a_camera_config_and_unknown_keys_are_named():
    s = settings("+exp=dagger", "model=camera", "env.camera={width:32,height:40,view:road}")
    assert s.env.camera == CameraConfig(width=32, height=40, view="road") and s.model.camera_vector == "observation"
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['widht'\]; known: \['width'"):
        settings("+exp=dagger_camera", "+env.camera.widht=32")
