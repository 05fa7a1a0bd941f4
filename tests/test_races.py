"""Races on real TORCS: racer's cars among built-in robots, several racer cars in one race, race results."""

import csv
import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from racer.envs import EndReason, Opponent, RaceConfig, TerminationConfig, TorcsEnv, TorcsEnvConfig
from racer.envs.simple_driver import SimpleDriver
from racer.evaluate import SimplePolicy
from racer.evaluation import CarResult, run_races
from racer.keys import ACTION, CONTACT, NEXT, OBSERVATION, SCR
from racer.models import Student, StudentPolicy
from racer.task import make_env
from racer.transforms import TransformsConfig

pytestmark = pytest.mark.torcs


def test_racer_cars_of_one_race_tick_together(port):
    """Two racer cars (grid slots 1 and 3) and inferno 1 (slot 2): one env whose batch is the two cars."""
    race = RaceConfig(session="race", racers=2, opponents=(Opponent("inferno", 1),), grid=(1, 3))
    env = TorcsEnv(TorcsEnvConfig(race=race, port=port, reward="race"))
    driver = SimpleDriver()
    try:
        td = env.reset()
        assert env.batch_size == torch.Size([2])
        assert td[SCR, "racePos"].flatten().tolist() == [1.0, 3.0]
        assert ((td[SCR, "opponents"] < 200).sum(-1) == 2).all()  # each sees the other two cars
        first = td[SCR].clone()
        for _ in range(150):
            td = env.step(driver(td))[NEXT]
            clock = td[SCR, "curLapTime"].flatten()
            assert clock[0] == clock[1]  # the same tick for both cars
            assert td[CONTACT].shape == (2, 1) and td["reward_terms"].shape == (2, 14)
        assert (td[SCR, "distRaced"] > 10).all()
        with pytest.raises(ValueError, match="share its episode"):
            env.reset(TensorDict(_reset=torch.tensor([[True], [False]]), batch_size=[2]))
        again = env.reset()
        assert torch.equal(again[SCR, "angle"], first["angle"]) and torch.equal(again[SCR, "racePos"], first["racePos"])
    finally:
        env.close()


def test_one_cars_end_ends_the_race_for_every_car(port):
    race = RaceConfig(racers=2)
    env = TorcsEnv(TorcsEnvConfig(race=race, port=port, termination=TerminationConfig(max_ticks=30)))
    try:
        td = env.reset()
        for _ in range(29):
            td = env.step(SimpleDriver()(td))[NEXT]
        assert not td["done"].any()
        td = env.step(SimpleDriver()(td))[NEXT]
        assert td["done"].all() and td["truncated"].all()
        assert set(td["end_reason"].flatten().tolist()) <= {int(EndReason.TIME_LIMIT), int(EndReason.RACE_OVER)}
    finally:
        env.close()


def test_a_retired_car_is_parked_while_the_other_races_on(port):
    """env.retire: car 1 steers full left off the track and is parked (its rows done with its own end, no reward)
    while car 0 drives on; the next reset starts both again."""
    env = TorcsEnv(TorcsEnvConfig(race=RaceConfig(racers=2), port=port, retire=True))
    driver = SimpleDriver()
    try:
        td = env.reset()
        ended = None
        for tick in range(600):
            td = driver(td)
            td["command", "steer"][1] = 1.0
            td = env.step(td)[NEXT]
            if ended is None and td["done"][1].item():
                ended, reason, raced = tick, td["end_reason"][1].item(), td[SCR, "distRaced"][0].item()
                assert reason in (EndReason.OFF_TRACK, EndReason.STUCK)  # its own end, not the race's
            elif ended is not None:
                assert td["done"][1].item() and td["end_reason"][1].item() == reason
                assert td["reward"][1].item() == 0.0
            assert not td["done"][0].item()
        assert ended is not None and ended < 400, ended
        assert td[SCR, "distRaced"][0].item() > raced + 50  # car 0 raced on
        assert abs(td[SCR, "speedX"][1].item()) < 1.0  # car 1 parked
        again = env.reset()
        assert not again["done"].any() and (again[SCR, "distRaced"] < 1).all()
    finally:
        env.close()


def test_random_grid_is_drawn_per_episode_and_seeded(port):
    race = RaceConfig(opponents=(Opponent("inferno", 1), Opponent("inferno", 2)))
    starts = []
    for _ in range(2):
        env = TorcsEnv(TorcsEnvConfig(race=race, port=port, random_grid=True))
        env.set_seed(5)
        try:
            starts.append([int(env.reset()[SCR, "racePos"].item()) for _ in range(5)])
        finally:
            env.close()
    assert starts[0] == starts[1] and len(set(starts[0])) > 1  # seeded, and not one slot every time
    assert set(starts[0]) <= {1, 2, 3}
    # a checkpoint's generator state goes on with the draws: two resets, then a fresh env draws the other three
    env = TorcsEnv(TorcsEnvConfig(race=race, port=port, random_grid=True))
    env.set_seed(5)
    try:
        first = [int(env.reset()[SCR, "racePos"].item()) for _ in range(2)]
        state = env.grid_rng_state()
    finally:
        env.close()
    env = TorcsEnv(TorcsEnvConfig(race=race, port=port, random_grid=True))
    env.set_seed(99)
    env.set_grid_rng_state(state)
    try:
        assert first + [int(env.reset()[SCR, "racePos"].item()) for _ in range(3)] == starts[0]
        with pytest.raises(ValueError, match="2 random-grid states for 1 lanes"):
            env.set_grid_rng_state(state * 2)
    finally:
        env.close()


def test_run_races_writes_results_with_the_robots_standings(port, tmp_path):
    race = RaceConfig(session="race", opponents=(Opponent("inferno", 1),), grid=(2,), laps=1)
    env = TorcsEnvConfig(race=race, port=port, termination=TerminationConfig(max_ticks=400))
    summary = run_races([SimplePolicy()], ["simple"], env, TransformsConfig(), tmp_path, races=2, echo=lambda s: None)
    cars = [CarResult(**c) for c in summary["cars"]]
    assert [c.race for c in cars] == [0, 1] and all(c.start == 2 and c.end_reason == "TIME_LIMIT" for c in cars)
    assert cars[0] == CarResult(**{**summary["cars"][1], "race": 0})  # the same race twice
    assert all(c.field_damage is not None for c in cars)
    standings = (tmp_path / "standings.csv").read_text().splitlines()
    assert len(standings) == 1 + 2 * 2 and any(",inferno,1," in row for row in standings)
    assert json.loads((tmp_path / "races.json").read_text())["totals"]["simple"]["races"] == 2
    assert (tmp_path / "positions.png").stat().st_size > 0 and (tmp_path / "races.csv").is_file()


def test_a_widened_student_drives_exactly_as_before_on_an_empty_track(port):
    """A stage-1 student and its stage-2 widening (racer.models.expand) on real TORCS: every action equal to the
    last bit, and so every tick."""
    torch.manual_seed(3)
    student = Student()
    runs = []
    for stage, model in ((1, student), (2, student.to_stage2())):
        env = make_env(TorcsEnvConfig(port=port), TransformsConfig(stage=stage))
        env.transform.eval()
        policy = StudentPolicy(model)
        actions = []
        try:
            td = env.reset()
            for _ in range(250):
                td = policy(td)
                actions.append(td[ACTION].clone())
                td = env.step(td)[NEXT]
                assert td[OBSERVATION].shape[-1] == (32 if stage == 1 else 68)
                if td["done"].item():
                    break
        finally:
            env.close()
        runs.append(torch.stack(actions))
    assert runs[0].shape == runs[1].shape and len(runs[0]) > 50
    assert torch.equal(runs[0], runs[1])
    assert np.isfinite(runs[0].numpy()).all()


def test_stage_2_episodes_count_positions_gained_and_contacts(port):
    from torchrl.envs.utils import check_env_specs

    race = RaceConfig(session="race", opponents=(Opponent("inferno", 2), Opponent("inferno", 3)), grid=(3,))
    env = make_env(TorcsEnvConfig(race=race, port=port, reward="race"), TransformsConfig(stage=2))
    try:
        check_env_specs(env)
        td = env.reset()
        assert td["episode", "start_position"].item() == 3
        for _ in range(300):
            td = env.step(SimplePolicy()(td))[NEXT]
        ep = td["episode"]
        assert ep["positions_gained"].item() == 3 - td[SCR, "racePos"].item()
        assert ep["start_position"].item() == 3 and ep["contacts"].item() >= 0
    finally:
        env.close()


def test_the_planning_teacher_passes_a_slower_robot_without_touching_it(port, tmp_path):
    """corkscrew, 1 lap of a race: a touring car (inferno 3) on pole, the planner second; it practises alone,
    then takes the lead without contact or damage."""
    from racer.teacher.planner import Planner, PlannerParams
    from racer.teacher.practice import practise
    from racer.warmup import track_and_car

    race = RaceConfig(session="race", opponents=(Opponent("inferno", 3),), grid=(2,), laps=1)
    model, car, _ = track_and_car(race, port, cache=tmp_path)
    planner = Planner(model, car, PlannerParams.named(None))
    practise(planner, race, port, 8)
    env = TorcsEnvConfig(race=race, port=port, termination=TerminationConfig(max_ticks=6000))
    summary = run_races([planner], ["planner"], env, TransformsConfig(aids=planner.aids), tmp_path, races=1,
                        echo=lambda s: None)  # fmt: skip
    car = CarResult(**summary["cars"][0])
    assert car.finished and car.position == 1 and car.gained == 1, car
    assert car.contacts == 0 and car.damage == 0


def test_start_noise_races_repeat_with_their_seed(port, tmp_path):
    race = RaceConfig(session="race", opponents=(Opponent("inferno", 1),), grid=(2,), laps=1)
    env = TorcsEnvConfig(race=race, port=port, timeout_us=0, termination=TerminationConfig(max_ticks=400))
    noisy = TransformsConfig(start_noise=1.0, start_noise_ticks=150)
    torch.manual_seed(123)  # whatever ran before: each race seeds itself
    first = run_races([SimplePolicy()], ["simple"], env, noisy, tmp_path / "a", races=2, echo=lambda s: None)
    torch.randn(1000)
    again = run_races([SimplePolicy()], ["simple"], env, noisy, tmp_path / "b", races=2, echo=lambda s: None)
    assert first["cars"] == again["cars"]  # to the centimetre raced
    assert (tmp_path / "a" / "races.csv").read_text() == (tmp_path / "b" / "races.csv").read_text()
    assert first["cars"][0]["distance"] != first["cars"][1]["distance"]  # and the noise makes two races of one slot


class ConstantExpert:
    """An expert that would always steer ``steer`` at half throttle."""

    def __init__(self, steer: float) -> None:
        self.steer, self.calls = steer, 0

    def __call__(self, td):
        self.calls += 1
        return td.set(ACTION, torch.tensor([self.steer, 0.5]))


def test_race_telemetry_has_every_cars_ticks_and_the_experts_unexecuted_action(port, tmp_path):
    """Two racer cars and inferno 1, 120 ticks: telemetry/race_01.csv holds a row per car and tick with each
    car's expert's action beside its own, and the race is the one run without experts or telemetry."""
    from racer.evaluation.telemetry import read_rows

    race = RaceConfig(session="race", racers=2, opponents=(Opponent("inferno", 1),), grid=(1, 3), laps=1)
    env = TorcsEnvConfig(race=race, port=port, timeout_us=0, termination=TerminationConfig(max_ticks=120))
    torch.manual_seed(0)
    branched = StudentPolicy(Student(branched=True))  # car 1: its own pass decisions are recorded too
    policies = [SimplePolicy(), branched]
    experts = [ConstantExpert(0.25), ConstantExpert(-0.75)]
    plain = run_races(policies, ["a", "b"], env, TransformsConfig(), tmp_path / "plain", races=1, echo=lambda s: None)
    summary = run_races(policies, ["a", "b"], env, TransformsConfig(), tmp_path / "told", races=1,
                        echo=lambda s: None, telemetry="csv", experts=experts)  # fmt: skip
    assert summary["cars"] == plain["cars"]  # the experts drive nothing
    assert not (tmp_path / "plain" / "telemetry").exists()
    rows = read_rows(tmp_path / "told" / "telemetry" / "race_01.csv")
    assert len(rows) == 2 * 120 and [r["car"] for r in rows[:4]] == [0, 1, 0, 1] and rows[-1]["tick"] == 119
    assert {r["expert_steer"] for r in rows if r["car"] == 0} == {0.25}
    assert {r["expert_steer"] for r in rows if r["car"] == 1} == {-0.75}
    assert {r["expert_pass"] for r in rows} == {0}  # experts without a traffic view pass nowhere
    assert {r["policy_pass"] for r in rows if r["car"] == 0} == {0}  # a policy that decides no pass
    assert {r["policy_pass"] for r in rows if r["car"] == 1} <= {-1, 0, 1}
    assert rows[-1]["policy_pass"] == int(branched.pass_side)  # the decision of the last tick
    assert experts[0].calls == experts[1].calls == 120
    steer = [r["action_steer"] for r in rows if r["car"] == 0]
    assert len(set(steer)) > 1 and rows[-2]["distRaced"] > 5  # each car's own action and its raw fields
    gap = summary["expert_gap"]["b"]  # the mean |action - expert's| of car 1 over its 120 ticks, by band
    assert sum(b["ticks"] for b in gap.values()) == 120 and "expert_gap" not in plain
    mine = [r for r in rows if r["car"] == 1]
    mean = sum(abs(r["action_steer"] + 0.75) for r in mine) / 120
    assert sum(b["ticks"] * b["steer"] for b in gap.values() if b["ticks"]) / 120 == pytest.approx(mean, abs=1e-3)
    with pytest.raises(ValueError, match="1 experts for race.racers=2"):
        run_races(policies, ["a", "b"], env, TransformsConfig(), tmp_path / "x", races=1, experts=experts[:1])


def test_the_standings_agree_with_the_race_rows_however_slow_the_files_after_a_race(port, tmp_path, monkeypatch):
    """Under the 10 ms reply timeout the server drives on with the last command while racer is busy; a race's
    files (here a telemetry write that takes 3 s) come after racer has ended the race, and the robot logs the
    standings at the tick the restart arrives, so they are those of the finishing tick: racer's car's damage is
    the race row's and the standings' clock is that tick's."""
    import time

    from racer.evaluation import races as races_module
    from racer.teacher import Teacher

    write = races_module.write_rows
    monkeypatch.setattr(races_module, "write_rows", lambda *a: (time.sleep(3.0), write(*a)))
    race = RaceConfig(session="race", opponents=(Opponent("inferno", 1),), grid=(2,), laps=1)
    env = TorcsEnvConfig(race=race, port=port, timeout_us=10_000, termination=TerminationConfig(max_ticks=8000))
    summary = run_races([Teacher()], ["teacher"], env, TransformsConfig(), tmp_path, races=1, echo=lambda s: None,
                        telemetry="csv")  # fmt: skip
    rows = [row.split(",") for row in (tmp_path / "standings.csv").read_text().splitlines()]
    head, rows = rows[0], [dict(zip(rows[0], r)) for r in rows[1:]]
    assert "time" in head
    gaps = []
    for car in summary["cars"]:
        assert car["finished"], car
        mine = next(r for r in rows if int(r["race"]) == car["race"] and r["module"] == "scr_server")
        assert float(mine["damage"]) == car["damage"]
        with open(tmp_path / "telemetry" / f"race_{car['race'] + 1:02d}.csv") as f:
            last = list(csv.DictReader(f))[-1]
        finish = sum(car["laps"]) + float(last["curLapTime"])  # the race's clock on the finishing tick
        gaps.append(float(mine["time"]) - finish)
    # within a tick of the finishing tick: not after the 3 s of the write (6 s of 10 ms timeouts), nor after the
    # up to 2 s the console engine simulates on before it ends a race that a client ended
    assert all(abs(gap) < 0.03 for gap in gaps), gaps


def test_a_lead_in_hands_the_car_over_where_asked_in_every_race(port, tmp_path):
    """LeadIn on real TORCS, in the pack (slot 2 behind inferno 1): the scripted driver drives until the car has
    raced 120 m, the policy after; each race (each reset) starts with the expert again."""
    from racer.training.lead_in import LeadIn

    simple, calls = SimplePolicy(), []
    log = lambda who, policy: lambda td: (calls.append((who, float(td[SCR, "distRaced"]))), policy(td))[1]  # noqa: E731
    lead = LeadIn(120.0, 120.0, expert=log("expert", simple), policy=log("policy", simple))
    race = RaceConfig(session="race", opponents=(Opponent("inferno", 1),), grid=(2,), laps=1)
    env = TorcsEnvConfig(race=race, port=port, termination=TerminationConfig(max_ticks=900))
    summary = run_races([lead], ["lead-in"], env, TransformsConfig(), tmp_path, races=2, echo=lambda s: None)
    assert [c["distance"] > 150 for c in summary["cars"]] == [True, True]
    starts = [i for i, (_, d) in enumerate(calls) if i == 0 or d < calls[i - 1][1]]
    assert len(starts) == 2  # two races
    for begin, end in zip(starts, starts[1:] + [len(calls)]):
        race_calls = calls[begin:end]
        handover = next(i for i, (who, _) in enumerate(race_calls) if who == "policy")
        assert all(who == "expert" and d < 120.0 for who, d in race_calls[:handover])
        assert race_calls[handover][1] >= 120.0 and all(who == "policy" for who, _ in race_calls[handover:])
