"""Races without TORCS: the grid and race file, stage 2's reward terms, input-layer expansion."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from racer.envs import Opponent, RaceConfig
from racer.envs.reward import race_terms
from racer.envs.torcs.paths import torcs_paths
from racer.envs.torcs.race_file import race_xml
from racer.envs.torcs_lane import draw_grid
from racer.models import Student
from racer.models.actor_critic import make_actor, make_critic
from racer.models.expand import WidenedLinear, empty_track_columns, widen_inputs
from racer.transforms.observation import ObservationLayout

FIELD = tuple(Opponent("inferno", i) for i in (1, 2, 3))


def test_grid_slots_place_racer_cars_among_the_robots():
    race = RaceConfig(racers=2, driver_index=3, opponents=FIELD, grid=(2, 5))
    assert race.drivers() == [("inferno", 1), ("scr_server", 3), ("inferno", 2), ("inferno", 3), ("scr_server", 4)]
    assert RaceConfig(opponents=FIELD).drivers()[0] == ("scr_server", 0)  # no grid: racer's car first
    xml = race_xml(RaceConfig(session="race", opponents=FIELD, grid=(4,)))
    assert '<attstr name="type" val="race"/>' in xml and '<section name="Race">' in xml
    assert xml.index('name="module" val="inferno"') < xml.index('name="module" val="scr_server"')


@pytest.mark.parametrize("bad, word", [
    (dict(grid=(1, 1), racers=2), "distinct slot"), (dict(grid=(5,)), "distinct slot"),
    (dict(racers=0), "at least one"), (dict(driver_index=8, racers=3), "at most 10"),
    (dict(session="qualifying"), "sessions"),
])  # fmt: skip
def test_bad_races_are_refused_with_the_value(bad, word):
    with pytest.raises(ValueError, match=word):
        RaceConfig(opponents=FIELD, **bad).validate()


def test_unknown_robots_and_indices_are_refused():
    paths = torcs_paths()
    if paths.problems():
        pytest.skip("TORCS's data is needed to list the robots")  # pragma: no cover - CI installs it
    with pytest.raises(ValueError, match=r"inferno has driver indices \[1, 2"):
        RaceConfig(opponents=(Opponent("inferno", 11),)).validate(paths)
    with pytest.raises(ValueError, match="racers=N"):
        RaceConfig(opponents=(Opponent("scr_server", 1),)).validate(paths)


def test_random_grids_are_seeded_and_distinct():
    race = RaceConfig(racers=2, opponents=FIELD)
    draws = [draw_grid(race, np.random.default_rng(7)) for _ in range(2)]
    assert draws[0] == draws[1]
    many = {draw_grid(race, np.random.default_rng(s)) for s in range(40)}
    assert all(len(set(g)) == 2 and all(1 <= x <= 5 for x in g) for g in many) and len(many) > 5
    assert any(g[0] > g[1] for g in many)  # either car may start ahead


def fields(pos, opponents, damage=0.0):
    return {"racePos": [pos], "opponents": opponents, "damage": [damage]}


def test_race_terms_proximity_overtake_contact():
    far = [200.0] * 36
    assert race_terms(fields(3, far), fields(3, far), False) == {"proximity": 0.0, "overtake": 0.0, "contact": 0.0}
    near = [4.0] + [200.0] * 35
    terms = race_terms(fields(2, near), fields(3, far), True)
    assert terms["proximity"] == pytest.approx(-0.1 * 0.6) and terms["overtake"] == 5.0 and terms["contact"] == -5.0
    assert race_terms(fields(4, far), fields(2, far), False)["overtake"] == -10.0  # two places lost


def test_widened_networks_act_bit_for_bit_as_before_on_an_empty_track():
    torch.manual_seed(0)
    obs = torch.randn(512, 35)  # a stage-1 observation with a 3-value preview
    wide = empty_track_columns(obs)
    assert wide.shape == (512, 71) and torch.equal(wide[:, 32:68], torch.ones(512, 36))
    assert torch.equal(wide[:, :32], obs[:, :32]) and torch.equal(wide[:, 68:], obs[:, 32:])
    student = Student(ObservationLayout(preview=(20.0, 50.0, 100.0)))
    assert torch.equal(student.to_stage2()(wide), student(obs))
    actor = make_actor(35)
    before = actor(TensorDict(observation=obs, batch_size=[512]))["loc"]
    widen_inputs(actor)
    assert torch.equal(actor(TensorDict(observation=wide, batch_size=[512]))["loc"], before)
    critic = make_critic(35)
    action = torch.rand(512, 2) * 2 - 1
    q = critic(TensorDict(observation=obs, action=action, batch_size=[512]))["state_action_value"]
    widen_inputs(critic)
    assert torch.equal(critic(TensorDict(observation=wide, action=action, batch_size=[512]))["state_action_value"], q)


def test_the_opponent_columns_learn_and_merge_into_a_plain_layer(tmp_path):
    student = Student().to_stage2()
    assert isinstance(student.net[0], WidenedLinear) and student.obs_dim == 68 and student.observation.stage == 2
    x = torch.rand(64, 68)
    loss = (student(x) - 0.5).pow(2).mean()
    loss.backward()
    assert student.net[0].new.weight.grad.abs().sum() > 0  # traffic can teach the new columns
    with torch.no_grad():
        student.net[0].new.weight.normal_()
    student.save(tmp_path / "s.pt")
    plain = Student.load(tmp_path / "s.pt")
    assert isinstance(plain.net[0], torch.nn.Linear) and plain.obs_dim == 68
    assert torch.allclose(plain(x), student(x), atol=1e-6)
    with pytest.raises(ValueError, match="stage 2 already"):
        student.to_stage2()
    logged = Student().to_stage2("log")
    logged.save(tmp_path / "log.pt")
    assert Student.load(tmp_path / "log.pt").observation == ObservationLayout(stage=2, opponent_encoding="log")
    assert plain.observation.opponent_encoding == "linear"
    with pytest.raises(ValueError, match="widened already"):
        widen_inputs(student.net)


def test_a_race_field_shares_one_opponent_encoding(tmp_path):
    from racer.conf import EvaluateConfig
    from racer.evaluate import race_field
    from racer.models import StudentPolicy
    from racer.transforms import TransformsConfig

    Student().save(tmp_path / "stage1.pt")
    Student(ObservationLayout(stage=2, opponent_encoding="linear")).save(tmp_path / "linear.pt")
    mine = StudentPolicy(Student(ObservationLayout(stage=2, opponent_encoding="log")))
    transforms = TransformsConfig().with_observation(mine.observation)
    assert transforms.stage == 2 and transforms.opponent_encoding == "log"
    cfg = EvaluateConfig(rivals=[str(tmp_path / "stage1.pt")])
    policies, _, race_transforms = race_field(cfg, mine, "mine", transforms)
    assert policies[1].observation == mine.observation  # widened to the race's encoding
    assert race_transforms.opponent_encoding == "log"
    with pytest.raises(ValueError, match="'opponent_encoding': 'linear'.*another car .*'opponent_encoding': 'log'"):
        race_field(EvaluateConfig(rivals=[str(tmp_path / "linear.pt")]), mine, "mine", transforms)


def test_a_race_field_refuses_cars_that_read_the_lap_clock_differently(tmp_path):
    from racer.conf import EvaluateConfig
    from racer.evaluate import race_field
    from racer.models import StudentPolicy
    from racer.transforms import TransformsConfig

    Student(ObservationLayout(lap_clock=False)).save(tmp_path / "blind.pt")
    mine = StudentPolicy(Student())
    transforms = TransformsConfig().with_observation(mine.observation)
    with pytest.raises(ValueError, match="'lap_clock': False.*another car .*'lap_clock': True"):
        race_field(EvaluateConfig(rivals=[str(tmp_path / "blind.pt")]), mine, "mine", transforms)
    Student().save(tmp_path / "same.pt")
    _, _, race_transforms = race_field(EvaluateConfig(rivals=[str(tmp_path / "same.pt")]), mine, "mine", transforms)
    assert race_transforms.observation == ObservationLayout()


def test_a_race_field_drives_each_car_through_its_own_aids(tmp_path):
    from dataclasses import replace

    from racer.conf import EvaluateConfig
    from racer.evaluate import race_field
    from racer.models import StudentPolicy
    from racer.transforms import AidsConfig, TransformsConfig

    Student(aids=AidsConfig(max_gear=7, tcs_sigma0=21.5).to_dict()).save(tmp_path / "seven.pt")
    mine = StudentPolicy(Student())
    cfg = EvaluateConfig(rivals=[str(tmp_path / "seven.pt")])
    cfg = replace(cfg, transforms=replace(cfg.transforms, aids=replace(cfg.transforms.aids, abs_enabled=True)))
    transforms = cfg.transforms.resolve(mine.aids)
    _, _, race_transforms = race_field(cfg, mine, "mine", transforms)
    assert race_transforms.aids == (AidsConfig(abs_enabled=True), AidsConfig(max_gear=7, tcs_sigma0=21.5, abs_enabled=True))
    Student().save(tmp_path / "same.pt")
    _, _, alike = race_field(EvaluateConfig(rivals=[str(tmp_path / "same.pt")]), mine, "mine", TransformsConfig())
    assert alike.aids == AidsConfig()  # cars alike: one AidsConfig


def test_driving_aids_of_several_cars_apply_each_cars_own():
    from racer.transforms import AidsConfig, DrivingAids
    from racer.transforms.aids import apply_aids

    scr = TensorDict({"wheelSpinVel": torch.tensor([[90.0, 90.0, 120.0, 120.0]] * 2), "speedX": torch.full((2, 1), 100.0),
                      "curLapTime": torch.full((2, 1), 20.0), "trackPos": torch.zeros(2, 1),
                      "gear": torch.full((2, 1), 6.0), "rpm": torch.full((2, 1), 9000.0)}, batch_size=[2])  # fmt: skip
    td = TensorDict({"action": torch.tensor([[0.1, 1.0], [0.1, 1.0]]), "scr": scr}, batch_size=[2])
    cars = (AidsConfig(), AidsConfig(max_gear=7, tcs_sigma0=40.0))
    out = DrivingAids(cars)._inv_call(td.clone())
    for i, cfg in enumerate(cars):
        want = apply_aids(td["action"][i], scr[i], cfg)
        for name, value in want.items():
            assert torch.equal(out["command", name][i], value), name
    assert not torch.equal(out["command", "accel"][0], out["command", "accel"][1])  # traction control differs
    with pytest.raises(ValueError, match="aids of 3 cars; the env's batch is \\(2,\\)"):
        DrivingAids(cars + (AidsConfig(),))._inv_call(td.clone())


def test_the_expert_gap_is_averaged_by_the_nearest_cars_distance():
    from racer.evaluation.races import expert_gap, gap_samples

    def row(nearest, steer, pedal):
        sectors = {f"opponents_{k}": 200.0 for k in range(36)}
        sectors["opponents_20"] = nearest
        return {**sectors, "action_steer": steer, "expert_steer": 0.0, "action_accel_brake": pedal,
                "expert_accel_brake": 1.0}  # fmt: skip

    rows = [row(3.0, 0.5, 0.0), row(4.9, -0.3, 1.0), row(12.0, 0.1, 0.5), row(200.0, 0.2, 1.0), row(60.0, 0.0, 1.0)]
    samples = gap_samples(rows)
    assert samples[0].tolist() == [3.0, 0.5, 1.0] and samples[1].tolist() == [4.9, 0.3, 0.0]
    gap = expert_gap(samples)
    assert list(gap) == ["0-5 m", "5-10 m", "10-20 m", "20-50 m", "50-200 m"]
    assert gap["0-5 m"] == {"ticks": 2, "steer": 0.4, "accel_brake": 0.5}
    assert gap["5-10 m"] == {"ticks": 0, "steer": None, "accel_brake": None}
    assert gap["10-20 m"]["ticks"] == 1 and gap["50-200 m"] == {"ticks": 2, "steer": 0.1, "accel_brake": 0.0}


def test_telemetry_expert_is_a_policy_built_from_the_config_alone():
    from racer.conf import TelemetryNode

    assert TelemetryNode(expert="planner").expert == "planner" and TelemetryNode().races is False
    with pytest.raises(ValueError, match="telemetry.expert='student': choose one of"):
        TelemetryNode(expert="student")


def test_race_totals_carry_the_finishing_rate_interval():
    from racer.evaluation.races import CarResult, summarise

    rows = [CarResult(race=i, car=0, policy="student", start=6, position=2, finished=i != 3) for i in range(10)]
    totals = summarise(rows)["student"]
    assert totals["finished"] == 9 and totals["finish_rate_ci"] == [0.596, 0.982]


def test_a_student_of_the_opponents_motion_keeps_it(tmp_path):
    from racer.conf import EvaluateConfig
    from racer.evaluate import race_field
    from racer.models import StudentPolicy
    from racer.transforms import TransformsConfig

    moving = ObservationLayout(stage=2, opponent_encoding="log", opponent_motion=True)
    Student(moving).save(tmp_path / "motion.pt")
    student = Student.load(tmp_path / "motion.pt")
    assert student.observation == moving and student.obs_dim == 104
    assert ObservationLayout.of_size(68 + 36 + 5, preview=(1, 2, 3, 4, 5), opponent_motion=True).stage == 2
    with pytest.raises(ValueError, match="104 inputs with a 0-value preview read no stage"):
        ObservationLayout.of_size(104)  # without the motion, 104 inputs are no observation (a checkpoint's obs_dim)
    with pytest.raises(ValueError, match="68 inputs .* and the opponents. motion"):
        ObservationLayout.of_size(68, opponent_motion=True)
    with pytest.raises(ValueError, match="opponent_motion=true at stage 1"):
        ObservationLayout(opponent_motion=True)
    mine = StudentPolicy(student)
    transforms = TransformsConfig().with_observation(mine.observation)
    assert transforms.opponent_motion and transforms.observation.size == 104
    Student(ObservationLayout(stage=2, opponent_encoding="log")).save(tmp_path / "still.pt")
    Student().save(tmp_path / "stage1.pt")
    motion = "'opponent_motion': False, 'commands': ''}, another car .*'opponent_motion': True, 'commands': ''}"
    with pytest.raises(ValueError, match=motion):
        race_field(EvaluateConfig(rivals=[str(tmp_path / "still.pt")]), mine, "mine", transforms)
    with pytest.raises(ValueError, match="not to one with the opponents' motion"):
        race_field(EvaluateConfig(rivals=[str(tmp_path / "stage1.pt")]), mine, "mine", transforms)
    policies, _, race_transforms = race_field(EvaluateConfig(rivals=[str(tmp_path / "motion.pt")]), mine, "mine", transforms)
    assert race_transforms.opponent_motion and all(p.observation.opponent_motion for p in policies)


def test_lead_in_draws_each_episodes_distance_in_its_range_from_its_own_seed():
    from racer.training.lead_in import LeadIn

    draws = [LeadIn(100.0, 500.0, seed="0/1").start() for _ in range(2)]
    assert draws[0] == draws[1]  # the same seed, the same first draws
    lead = LeadIn(100.0, 500.0, seed=3)
    many = [lead.start() for _ in range(200)]
    assert all(100.0 <= d <= 500.0 for d in many) and max(many) - min(many) > 300.0
    assert LeadIn(0.0, 0.0).distance == 0.0
    with pytest.raises(ValueError, match="from 50 to 10 m"):
        LeadIn(50, 10)


def test_selection_ranks_finishes_then_places_gained_against_damage_then_race_time():
    from racer.evaluation.races import selection_key

    row = lambda finished, position, damage, time=None: {"races_finished": finished, "race_position": position,  # noqa: E731
                                                         "race_damage": damage, "race_time": time}  # fmt: skip
    passer, clean = row(3, 4.0, 150.0, 240.0), row(3, 5.0, 0.0, 230.0)
    assert selection_key(passer) < selection_key(clean)  # a place gained is worth 200 points of damage
    assert selection_key(row(3, 4.0, 250.0)) > selection_key(clean)
    assert selection_key(row(3, 5.0, 0.0, 229.0)) < selection_key(clean) < selection_key(row(3, 5.0, 0.0, ""))
    assert selection_key(row(2, 1.0, 0.0, 200.0)) > selection_key(row(3, 6.0, 900.0))  # finishing first of all
