"""High-level commands (racer.transforms.command): the schedule, the one-hot key and its spec, the scores, and the
planner holding each commanded band on a real-TORCS lap."""

import json
import subprocess
import sys

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Composite, Unbounded

from racer.transforms import ObservationLayout, TransformsConfig
from racer.protocol import OPPONENT_RANGE
from racer.transforms.command import (BANDS, COMMANDS, HIGH_LEVEL_COMMAND, TRAFFIC_COMMANDS, CommandSchedule,
                                      CommandTransform, SegmentScore, command_success)  # fmt: skip
from racer.transforms.mirror import mirror_observation


def test_a_schedule_switches_command_every_segment_and_repeats_by_seed():
    a, b = CommandSchedule(segment=(200, 500), seed=3), CommandSchedule(segment=(200, 500), seed=3)
    indices = [a.index_at(d) for d in range(0, 20_000, 10)]
    assert indices == [b.index_at(d) for d in range(0, 20_000, 10)]
    lengths = [e - a.start_of(k) for k, e in enumerate(a.ends)]
    assert min(lengths) >= 200 and max(lengths) <= 500 and len(a.ends) > 30
    assert all(x != y for x, y in zip(a.indices, a.indices[1:]))  # a new command at every segment's end
    assert set(a.indices) == {0, 1, 2}
    other = CommandSchedule(seed=4)
    other.index_at(20_000)
    assert other.indices[: len(a.indices)] != a.indices[: len(other.indices)]  # another seed, other commands
    with pytest.raises(ValueError, match="0 < low <= high"):
        CommandSchedule(segment=(300, 100))


def _td(raced: float, pos: float) -> TensorDict:
    return TensorDict(scr=TensorDict(distRaced=torch.tensor([raced]), trackPos=torch.tensor([pos])),
                      observation=torch.zeros(32))  # fmt: skip


def test_the_transform_writes_the_one_hot_with_its_spec_and_scores_each_segment():
    torch.manual_seed(0)
    t = CommandTransform(segment=(200, 200), settle=50)
    out = t._reset(TensorDict(), _td(0.0, 0.0))
    schedule = t.cars[0].schedule
    first = COMMANDS[schedule.index_at(0.0)]
    assert out[HIGH_LEVEL_COMMAND].tolist() == [float(c == first) for c in COMMANDS]
    assert out["observation"].shape == (35,) and out["observation"][32:].tolist() == out[HIGH_LEVEL_COMMAND].tolist()
    low, high = BANDS[first]
    inside = (low + high) / 2
    for raced in range(1, 200):  # segment 0: 49 ticks settle, then 150 scored, 100 of them in the band
        t._step(TensorDict(), _td(float(raced), inside if raced < 150 else (1.0 if low < 0 else -0.9)))
    second = COMMANDS[schedule.index_at(200.0)]
    step = t._step(TensorDict(), _td(200.0, 0.0))
    assert step[HIGH_LEVEL_COMMAND].argmax().item() == COMMANDS.index(second) != COMMANDS.index(first)
    s0 = t.scores()[0]
    assert (s0.command, s0.ticks, s0.in_band, s0.left_track) == (first, 150, 100, False)
    assert s0.success == pytest.approx(100 / 150)
    t._step(TensorDict(), _td(201.0, 1.2))  # off the track: the second segment scores 0
    assert t.scores()[1].left_track and t.scores()[1].success == 0.0
    spec = t.transform_observation_spec(Composite(observation=Unbounded(shape=(32,))))
    assert spec[HIGH_LEVEL_COMMAND].is_in(out[HIGH_LEVEL_COMMAND]) and spec["observation"].shape == (35,)


def test_command_success_averages_per_command():
    scores = [SegmentScore("keep_left", 10, 5), SegmentScore("keep_left", 10, 10), SegmentScore("keep_right", 0, 0),
              SegmentScore("follow_line", 10, 10, left_track=True)]  # fmt: skip
    out = command_success(scores)
    assert out["keep_left"] == {"segments": 2, "success": 0.75, "left_track": 0}
    assert out["keep_right"] == {"segments": 0, "success": None, "left_track": 0}  # nothing scored
    assert out["follow_line"] == {"segments": 1, "success": 0.0, "left_track": 1}


def test_the_layout_carries_the_command_and_a_bad_setting_is_named():
    layout = TransformsConfig(commands=True, preview=[50]).observation
    assert layout.size == 32 + 1 + 3 and layout.names()[-3:] == [f"command[{c}]" for c in COMMANDS]
    low, high = layout.bounds()
    assert low[-3:].tolist() == [0, 0, 0] and high[-3:].tolist() == [1, 1, 1]
    assert ObservationLayout.of_size(36, (50.0,), commands=True) == layout
    with pytest.raises(ValueError, match="command segment"):
        TransformsConfig(commands=True, command_segment=[100, 50])


def _race_td(raced: float, position: float, opponents: dict[int, float]) -> TensorDict:
    sectors = torch.full((36,), OPPONENT_RANGE)
    for sector, distance in opponents.items():
        sectors[sector] = distance
    scr = TensorDict(distRaced=torch.tensor([raced]), trackPos=torch.tensor([0.0]), racePos=torch.tensor([position]),
                     opponents=sectors)  # fmt: skip
    return TensorDict(scr=scr, observation=torch.zeros(68))


def test_traffic_commands_score_the_side_of_each_pass_and_holding_behind():
    torch.manual_seed(0)
    t = CommandTransform(segment=(300, 300), settle=50, command_set="traffic")
    t._reset(TensorDict(), _race_td(0.0, 3, {18: 30.0}))
    first = TRAFFIC_COMMANDS[t.cars[0].schedule.index_at(0.0)]
    for raced in range(1, 300):  # past the settle: one pass with the other car on our right, one on our left
        position = 3 if raced < 100 else 2 if raced < 200 else 1
        beside = {27: 2.0} if raced == 100 else {9: 2.0} if raced == 200 else {18: 30.0}  # +95 / -85 degrees
        t._step(TensorDict(), _race_td(float(raced), position, beside))
    t._step(TensorDict(), _race_td(300.0, 1, {18: 30.0}))
    score = t.scores()[0]
    assert score.command == first and score.passes == [1, -1] and score.traffic_ticks > 0
    assert score.success == (0.5 if first != "hold" else 0.0)  # one pass of two on each side; hold passed
    held = SegmentScore("hold", ticks=10, traffic_ticks=5)
    assert held.success == 1.0 and SegmentScore("hold", ticks=10).success is None  # nobody ahead: nothing held
    assert SegmentScore("pass_left", ticks=10, traffic_ticks=5).success is None  # no pass: not scored
    out = command_success([SegmentScore("pass_left", 10, passes=[1, 1]), SegmentScore("pass_left", 10)],
                          TRAFFIC_COMMANDS)  # fmt: skip
    assert out["pass_left"] == {"segments": 1, "success": 1.0, "left_track": 0, "passes": 2}


def test_the_traffic_set_has_its_layout_its_mirror_and_a_bad_set_is_named():
    layout = TransformsConfig(stage=2, commands=True, command_set="traffic").observation
    assert layout.commands == "traffic" and layout.size == 68 + 3
    assert layout.names()[-3:] == [f"command[{c}]" for c in TRAFFIC_COMMANDS]
    obs = torch.zeros(2, layout.size)
    obs[0, -3 + TRAFFIC_COMMANDS.index("pass_left")] = obs[1, -3 + TRAFFIC_COMMANDS.index("hold")] = 1.0
    mirrored = mirror_observation(obs, layout)[:, -3:].argmax(-1).tolist()
    assert mirrored == [TRAFFIC_COMMANDS.index("pass_right"), TRAFFIC_COMMANDS.index("hold")]
    assert ObservationLayout(commands=True).commands == "road"  # as older checkpoints store it
    with pytest.raises(ValueError, match="command set 'overtake'"):
        TransformsConfig(commands=True, command_set="overtake")


@pytest.mark.torcs
def test_the_planner_holds_each_commanded_band_on_a_real_lap(tmp_path, port):
    out = tmp_path / "lap"
    cmd = [sys.executable, "-m", "racer.evaluate", f"hydra.run.dir={out}", f"env.port={port}", "env.timeout_us=0",
           "policy=planner", "planner.practice=1", "transforms.commands=true", "telemetry.plots=false"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "complete" and summary["observation"]["commands"] == "road"
    practised = summary["practice"]["commands"]  # each banded line practised as the racing line is
    assert set(practised) == {"keep_left", "keep_right"} and all(p["laps"] == 1 for p in practised.values())
    for name in COMMANDS:
        got = summary["commands"][name]
        assert got["segments"] >= 2 and got["left_track"] == 0 and got["success"] >= 0.9, (name, got)
    assert "commands: follow_line" in proc.stdout


@pytest.mark.torcs
def test_the_planner_passes_on_the_commanded_side_and_holds_when_told(tmp_path, port):
    """corkscrew, 1 lap behind a touring car (inferno 3), one command for the whole race (seed 0: hold, seed 1:
    pass_left, seed 3: pass_right): held, it stays second; told to pass left, it passes on the left; told right,
    it passes on no other side; never a contact."""
    from racer.envs import Opponent, RaceConfig, TerminationConfig, TorcsEnvConfig
    from racer.evaluation import run_races
    from racer.teacher.planner import Planner, PlannerParams
    from racer.teacher.practice import practise
    from racer.warmup import track_and_car

    race = RaceConfig(session="race", opponents=(Opponent("inferno", 3),), grid=(2,), laps=1)
    model, car, _ = track_and_car(race, port, cache=tmp_path)
    planner = Planner(model, car, PlannerParams.named(None), command_set="traffic")
    practise(planner, race, port, 8)
    env = TorcsEnvConfig(race=race, port=port, termination=TerminationConfig(max_ticks=6000))
    transforms = TransformsConfig(aids=planner.aids, commands=True, command_set="traffic", command_segment=[5000, 5000])
    got = {}
    for seed, command in ((0, "hold"), (1, "pass_left"), (3, "pass_right")):
        summary = run_races([planner], ["planner"], env, transforms, tmp_path / command, races=1, seed=seed,
                            echo=lambda s: None)  # fmt: skip
        success, result = summary["commands"]["planner"], summary["cars"][0]
        assert [name for name, c in success.items() if c["segments"] or c["passes"]] in ([command], []), success
        assert result["finished"] and result["contacts"] == 0, result
        got[command] = (result["position"], success[command])
    assert got["hold"][0] == 2 and got["hold"][1]["success"] == 1.0 and got["hold"][1]["passes"] == 0
    assert got["pass_left"][0] == 1 and got["pass_left"][1]["success"] == 1.0
    assert got["pass_right"][1]["success"] in (None, 1.0)
