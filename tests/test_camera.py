"""Camera frames: the frame file and the TORCS home on hand-made data, and rendering instances on real TORCS
under Xvfb (frames of their own tick, deterministic, the console race's physics, depth, recovery)."""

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
def test_a_killed_x_server_ends_the_episode_and_the_next_reset_renders_again(port):
    env = TorcsEnv(port=port, camera=CameraConfig(width=48, height=32), on_crash="restart")
    try:
        td = env.reset()
        os.kill(env.instance._display.pid, signal.SIGKILL)  # TORCS dies at its next display update
        assert _until_done(env, td) == EndReason.SERVER_LOST
        td = env.reset()
        assert td["camera", "rgb"].float().std() > 10 and env.instance.starts == 2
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
