"""Camera frames: the frame file and the TORCS home on hand-made data, and rendering instances on real TORCS
under Xvfb (frames of their own tick, deterministic, the console race's physics, depth, recovery)."""

import csv
import json
import math
import os
import signal
import struct

import numpy as np
import pytest
import torch

from racer.envs import EndReason, RaceConfig, TorcsEnv
from racer.envs.torcs.camera import VIEWS, CameraConfig, FrameFile, FrameMismatch, write_gui_home
from racer.envs.torcs.instance import TorcsCrashed
from racer.envs.torcs.paths import torcs_paths
from racer.envs.torcs.race_file import race_xml

from conftest import command


def _write_slot(frames: FrameFile, seq: int, rgb_bottom_first: np.ndarray, begin: int | None = None) -> None:
    """What the robot writes for tick ``seq`` (camera.h): begin, end, time, then GL's rows, bottom row first."""
    at = 64 + frames._slot * (seq % frames.slots)
    struct.pack_into("<QQd", frames._map, at, seq if begin is None else begin, seq, 0.02 * seq)
    frames._map[at + 64 : at + 64 + rgb_bottom_first.size] = rgb_bottom_first.tobytes()


def test_the_frame_file_reads_a_whole_frame_of_its_tick_top_row_first(tmp_path):
    frames = FrameFile.create(CameraConfig(width=16, height=16), folder=tmp_path)
    try:
        gl_rows = np.zeros((16, 16, 3), np.uint8)
        gl_rows[0] = 200  # GL's first row is the image's bottom
        _write_slot(frames, 5, gl_rows)
        rgb, depth = frames.read(5)
        assert rgb.shape == (16, 16, 3) and rgb.dtype == np.uint8 and depth is None
        assert (rgb[-1] == 200).all() and (rgb[:-1] == 0).all()
        assert frames.time(5) == pytest.approx(0.1)
        with pytest.raises(FrameMismatch, match="holds tick 5 .* tick 9's frame"):  # same slot, another tick
            frames.read(9)
        _write_slot(frames, 6, gl_rows, begin=10)  # the robot began tick 10 over tick 6: a torn frame
        with pytest.raises(FrameMismatch):
            frames.read(6)
    finally:
        frames.close()
    assert not frames.path.exists()


@pytest.mark.parametrize("field, value, message", [
    ("width", 8, "env.camera.width=8"), ("height", 4096, "env.camera.height=4096"),
    ("view", "helicopter", "env.camera.view='helicopter': use one of"),
])  # fmt: skip
def test_a_bad_camera_setting_is_refused_by_name(field, value, message):
    with pytest.raises(ValueError, match=message):
        CameraConfig(**{field: value}).validate()


def test_the_rendering_home_puts_racer_first_with_a_bare_view(tmp_path):
    camera = CameraConfig(width=96, height=72, view="bonnet")
    write_gui_home(torcs_paths().datadir, tmp_path, race_xml(RaceConfig(), rendered=True), camera, "scr_server 1")
    screen = (tmp_path / "config" / "screen.xml").read_text()
    assert '<attnum name="x" val="96"/>' in screen and '<attnum name="y" val="72"/>' in screen
    assert 'name="state" val="disabled"' in (tmp_path / "config" / "sound.xml").read_text()
    graph = (tmp_path / "config" / "graph.xml").read_text()
    assert graph.count('<section name="Display Mode">') == 1
    assert f'name="camera" val="{VIEWS["bonnet"].camera}"' in graph and 'name="driver board" val="0"' in graph
    race = (tmp_path / "config" / "raceman" / "practice.xml").read_text()
    assert '"priority" val="1"' in race and '"display mode" val="normal"' in race
    assert (tmp_path / "config" / "raceman" / "quickrace.xml").is_file()  # TORCS lists the data folder's names


def test_a_missing_x_server_names_its_debian_package(monkeypatch):
    from racer.envs.torcs import camera
    from racer.envs.torcs.paths import TorcsNotInstalled

    monkeypatch.setattr(camera.shutil, "which", lambda program: None if program == "Xvfb" else "/usr/bin/" + program)
    with pytest.raises(TorcsNotInstalled, match=r"env.camera needs Xvfb \(Debian package xvfb\); run `bash scripts/setup.sh`"):
        TorcsEnv(camera=CameraConfig())


def test_a_camera_with_several_racer_cars_is_refused():
    with pytest.raises(ValueError, match="race.racers"):
        TorcsEnv(camera=CameraConfig(), race=RaceConfig(racers=2))


def _drive(env, td, ticks, steer=0.05):
    return env.rollout(ticks, lambda td: td.update(command(accel=0.8, steer=steer)), auto_reset=False, tensordict=td)


@pytest.mark.torcs
def test_frames_are_of_their_own_tick_repeat_across_races_and_the_physics_is_the_console_race(port):
    env = TorcsEnv(port=port, camera=CameraConfig(width=64, height=48))
    try:
        assert env.observation_spec["camera", "rgb"].shape == (48, 64, 3)
        runs = []
        for _ in range(2):
            td = env.reset()
            times = []  # the race clock of the frame each step's policy sees: ticks 1 .. 150

            def policy(td):
                times.append((env.instance.frames.time(env.lanes[0]._tick), float(td["scr", "curLapTime"])))
                return td.update(command(accel=0.8, steer=0.05))

            out = env.rollout(150, policy, auto_reset=False, tensordict=td)
            runs.append((td["camera", "rgb"].clone(), out["next", "camera", "rgb"].clone(), out["next", "scr"]))
            frame_clock, lap_clock = np.array(times).T  # the lap clock runs one simulation step behind the race's
            assert np.allclose(frame_clock - lap_clock, 0.002, atol=1e-5), "a frame of another tick than its message's"
        assert env.instance.starts == 1  # the second race is the process's next, not a fresh TORCS
        (first_a, frames_a, scr_a), (first_b, frames_b, scr_b) = runs
        assert first_a.dtype == torch.uint8 and first_a.float().std() > 10  # a scene, not a blank window
        assert torch.equal(frames_a, frames_b) and torch.equal(first_a, first_b)  # one position, one frame
        assert (frames_a[-1].float() - frames_a[20].float()).abs().mean() > 5  # 60 m on: another picture
    finally:
        env.close()
    console = TorcsEnv(port=port)
    try:
        scr_console = _drive(console, console.reset(), 150)["next", "scr"]
    finally:
        console.close()
    for name, value in scr_console.items():
        torch.testing.assert_close(scr_a[name], value, rtol=0, atol=0, msg=name)


@pytest.mark.torcs
def test_depth_grows_up_the_road_ahead(port):
    env = TorcsEnv(port=port, camera=CameraConfig(width=64, height=48, view="road", depth=True))
    try:
        td = _drive(env, env.reset(), 30, steer=0.0)[-1]["next"]
    finally:
        env.close()
    depth = td["camera", "depth"][..., 0]
    assert depth.shape == (48, 64) and float(depth.min()) >= 0.0 and float(depth.max()) <= 1.0
    column = depth[24:, 32].flip(0)  # the image's centre column, from the bottom row to the horizon
    assert (column.diff() >= -1e-6).all(), f"depth falls somewhere up the straight: {column.tolist()}"
    assert column[-1] > column[0]


def _until_done(env, td, limit=400):
    """Step on (full throttle) until the episode ends; its end reason."""
    for _ in range(limit):
        td = env.step(td.update(command(accel=1.0)))["next"]
        if td["done"].item():
            return EndReason(int(td["end_reason"]))
    raise AssertionError(f"the episode did not end within {limit} steps")


@pytest.mark.torcs
@pytest.mark.parametrize("victim", ["xvfb", "torcs"])
def test_a_killed_x_server_or_torcs_ends_the_episode_and_the_next_reset_renders_again(port, victim):
    from racer.envs.torcs.processes import process_exists

    env = TorcsEnv(port=port, camera=CameraConfig(width=48, height=32), on_crash="restart")
    try:
        td = env.reset()
        display = env.instance._display.pid
        if victim == "xvfb":
            os.kill(display, signal.SIGKILL)  # TORCS dies at its next display update
        else:
            os.killpg(env.instance.pid, signal.SIGKILL)
        assert _until_done(env, td) == EndReason.SERVER_LOST
        td = env.reset()
        assert td["camera", "rgb"].float().std() > 10 and env.instance.starts == 2
        assert env.instance._display.pid != display and not process_exists(display)  # the old X server is gone
    finally:
        env.close()


@pytest.mark.torcs
def test_a_killed_x_server_is_a_clear_error_by_default(port):
    env = TorcsEnv(port=port, camera=CameraConfig(width=48, height=32))
    try:
        td = env.reset()
        os.kill(env.instance._display.pid, signal.SIGKILL)
        with pytest.raises(TorcsCrashed, match="on_crash='restart'"):
            _until_done(env, td)
    finally:
        env.close()


def test_grad_cam_of_a_known_cnn_is_its_hand_computed_map():
    from racer.explain.camera import column_weights, grad_cam, spatial_deviance, track_column

    torch.manual_seed(0)
    conv = torch.nn.Conv2d(3, 2, 3, bias=False)
    weights = torch.tensor([1.5, -0.5])  # y = sum_k w_k * sum_ij A_ij^k: dy/dA^k = w_k everywhere

    def f(x):
        return (conv(x).sum(dim=(-2, -1)) * weights).sum(-1, keepdim=True)

    images = torch.rand(2, 3, 6, 6)
    maps = grad_cam(f, conv, images)
    with torch.no_grad():
        a = conv(images)  # (2, 2, 4, 4); alpha_k = mean_ij w_k = w_k
        hand = torch.relu((weights[None, :, None, None] * a).sum(1, keepdim=True))
    hand = torch.nn.functional.interpolate(hand, size=(6, 6), mode="bilinear", align_corners=False)[:, 0]
    torch.testing.assert_close(maps, hand)
    w = column_weights(np.ones((1, 4, 5)))
    assert np.allclose(w, 0.2) and spatial_deviance(w, np.array([2.0])) == pytest.approx(1.2)  # (2+1+0+1+2)/5
    assert track_column(0.0, 64, 48, 40.0) == pytest.approx(31.5)  # straight ahead: the middle
    assert track_column(0.2, 64, 48, 40.0) < 31.5 < track_column(-0.2, 64, 48, 40.0)  # the track to the left


def test_seed_003s_cnn_has_table_1s_shapes_and_takes_any_batch():
    from racer.models.cnn import CnnEncoder

    enc = CnnEncoder((3, 50, 50))
    x = torch.rand(4, 2, 3, 50, 50)
    assert enc(x).shape == (4, 2, 512)
    shapes = []
    h = x.reshape(-1, 3, 50, 50)
    for m in enc.convs:
        h = m(h)
        if isinstance(m, torch.nn.Conv2d):
            shapes.append(tuple(h.shape[1:]))
    assert shapes == [(32, 22, 22), (64, 10, 10), (64, 8, 8)]
    with pytest.raises(ValueError, match="at least 22 pixels"):
        CnnEncoder((3, 20, 50))
    with pytest.raises(ValueError, match="model.cnn_norm='layer'"):
        CnnEncoder((3, 50, 50), norm="layer")


@pytest.mark.torcs
def test_torchrls_image_transforms_compose_on_the_camera_key(port):
    # Resize and GrayScale call torchvision, which has no CPU build for torch 2.13 on this machine's index
    from torchrl.envs import CatFrames, Compose, ToTensorImage, TransformedEnv
    from torchrl.envs.utils import check_env_specs

    pixels = [("camera", "rgb")]
    env = TransformedEnv(TorcsEnv(port=port, camera=CameraConfig(width=32, height=24)),
                         Compose(ToTensorImage(in_keys=pixels), CatFrames(4, dim=-3, in_keys=pixels)))  # fmt: skip
    try:
        check_env_specs(env)
        td = env.rollout(5, lambda td: td.update(command(accel=0.5)))
    finally:
        env.close()
    frames = td["next", "camera", "rgb"]
    assert frames.shape == (5, 12, 24, 32) and frames.dtype == torch.float32
    assert 0.0 <= frames.min() <= frames.max() <= 1.0 and frames.std() > 0.02


@pytest.mark.torcs
def test_the_pooled_image_is_the_mean_of_each_block_of_the_rendered_frame(port):
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from racer.transforms import TransformsConfig, build_transforms

    env = TransformedEnv(TorcsEnv(port=port, camera=CameraConfig(width=48, height=36)),
                         build_transforms(TransformsConfig(image=True, image_pool=3, steer_noise=0.0)))  # fmt: skip
    try:
        check_env_specs(env)
        td = env.rollout(5, lambda td: td.set("action", torch.tensor([0.0, 0.5])))
    finally:
        env.close()
    image, rgb = td["next", "image"], td["next", "camera", "rgb"].float() / 255.0
    assert image.shape == (5, 3, 12, 16) and env.observation_spec["image"].shape == (3, 12, 16)
    blocks = rgb.reshape(5, 12, 3, 16, 3, 3).mean(dim=(2, 4)).permute(0, 3, 1, 2)
    assert torch.allclose(image, blocks, atol=1e-6) and image.std() > 0.02


@pytest.mark.torcs
def test_the_camera_ppo_preset_trains_on_frames_and_its_weights_drive_evaluate(tmp_path, port):
    import subprocess
    import sys

    from test_ppo import evaluate, rows, train

    run = tmp_path / "ppo_camera"
    train(run, port, "+exp=ppo_steer_camera", "env.camera.width=64", "env.camera.height=64", "transforms.image_pool=2",
          "total_steps=512", "loss.frames_per_batch=256", "loss.epochs=1", "eval_every=0")  # fmt: skip
    assert [int(r["env_steps"]) for r in rows(run / "metrics.csv")] == [256, 512]
    state = torch.load(run / "checkpoint" / "state.pt", weights_only=True)
    assert state["loss"]["actor_network_params.module.0.module.trunk.convs.0.weight"].shape == (32, 3, 8, 8)
    critic = [k for k in state["loss"] if k.startswith("critic_network_params")]
    assert critic and not any("convs" in k for k in critic)  # model.share_cnn: the value head reads the actor's CNN
    head = state["loss"]["actor_network_params.module.0.module.trunk.head.1.weight"]
    assert head.shape == (512, 64 * 3 * 3)  # the CNN reads the 32 x 32 pooled image (64 x 64 frames, image_pool=2)
    summary = evaluate(tmp_path / "eval", port, run)
    assert summary["top_speed"] > 20.0  # the run's pedals and its frames: it drove off the grid
    out = tmp_path / "explain"
    explained = subprocess.run([sys.executable, "-m", "racer.explain", f"hydra.run.dir={out}", f"env.port={port}",
                                "policy=run", f"run={run}", "max_ticks=60", "strip=4"],
                               capture_output=True, text=True, timeout=300)  # fmt: skip
    assert explained.returncode == 0, explained.stdout[-2000:] + explained.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "grad_cam" and summary["ticks"] == 60
    assert len(summary["strip_ticks"]) == 4 and (out / "gradcam.png").stat().st_size > 1000
    rows_ = list(csv.DictReader((out / "gradcam.csv").open()))
    assert len(rows_) == 60 and list(rows_[0])[:5] == ["tick", "distFromStart", "action", "track_column", "deviance"]
    assert all(math.isfinite(float(r["track_column"])) for r in rows_)  # the reference column of every frame
    # A map that ReLU zeroes everywhere has no deviance (an almost untrained steer's evidence may be negative on
    # every frame; grad_cam's hand-computed test covers the maps): the summary counts the frames that have one.
    assert summary["deviance"]["frames"] == sum(math.isfinite(float(r["deviance"])) for r in rows_)
    bad = subprocess.run([sys.executable, "-m", "racer.train", f"hydra.run.dir={tmp_path / 'bad'}", "+exp=ppo_steer",
                          "transforms.image=true"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert bad.returncode != 0 and "transforms.image=true reads the camera's frame: give env.camera" in bad.stderr
