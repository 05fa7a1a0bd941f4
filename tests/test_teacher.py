"""The analytic teacher: parameters and determinism on TensorDicts, and a clean lap on real TORCS."""

import json

import pytest
import torch
from torchrl.envs import TransformedEnv

from racer.envs import RaceConfig, TorcsEnv
from racer.teacher import SPACE, Teacher, TeacherParams
from racer.transforms import build_transforms

from test_transforms import raw


def test_parameter_space_in_one_place(tmp_path):
    assert len(SPACE) == 50 and set(SPACE) == set(TeacherParams().to_flat())
    for name, (default, low, high) in SPACE.items():
        assert low <= default <= high, name
    with pytest.raises(ValueError, match="apex_coeff"):
        TeacherParams.from_flat({"apex_coeff": 1000.0})
    path = tmp_path / "best.json"
    TeacherParams.from_flat({"top_speed": 250.0, "seg_03": 1.1, "upshift_rpm": 17500.0}).save(path)
    loaded = TeacherParams.load(path)
    assert loaded.top_speed == 250.0 and loaded.segments[3] == 1.1
    # the aids' knobs travel into the one AidsConfig
    assert loaded.aids().upshift_rpm == 17500.0 and loaded.aids().downshift_rpm == 9000.0
    path.write_text(json.dumps({"no_such_knob": 1.0}))
    with pytest.raises(ValueError, match="no_such_knob"):
        TeacherParams.load(path)


def _tick(scr):
    """A td as TorcsEnv outputs it: the raw fields and the track's length."""
    return scr.empty().set("scr", scr).set("track_length", torch.full(scr.batch_size + (1,), 3608.4))


def test_teacher_is_a_deterministic_batched_policy():
    td = _tick(raw((3,)))
    a = Teacher()(td.clone())["action"]
    b = Teacher()(td.clone())["action"]
    assert a.shape == (3, 2) and torch.equal(a, b)
    assert a.abs().max() <= 1.0
    # a tight corner close ahead at 150 km/h: brake
    assert Teacher()(_tick(raw(track=[5.0] * 19, speedX=[150.0])))["action"][1].item() < 0
    # an open straight at 100 km/h: throttle
    assert Teacher()(_tick(raw(track=[200.0] * 19, speedX=[100.0])))["action"][1].item() > 0
    with pytest.raises(KeyError, match="track_length"):
        Teacher()(td.exclude("track_length"))


@pytest.mark.torcs
def test_teacher_laps_corkscrew_cleanly_and_repeatably(port):
    times = []
    for _ in range(2):
        env = TransformedEnv(TorcsEnv(port=port, race=RaceConfig(laps=1)), build_transforms())
        try:
            td = env.rollout(9000, Teacher(), break_when_any_done=True)
        finally:
            env.close()
        laps = td["next", "lap_time"].flatten()
        assert (laps > 0).sum() == 1, "the teacher did not complete its lap"
        assert (td["next", "scr", "trackPos"].abs() > 1).sum() == 0, "the teacher left the track"
        assert td["next", "scr", "damage"][-1].item() == 0
        times.append(laps.max().item())
    assert times[0] == times[1]  # deterministic physics, deterministic controller
    assert times[0] < 100.0
