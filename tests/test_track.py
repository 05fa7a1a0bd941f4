"""The track model from SCR sensors against TORCS's own geometry, and the plans made on it.

The warm-up lap and the planner's laps drive real TORCS; the ground truth is the track's XML segment list
(``tests/track_truth.py``), which racer itself never reads.
"""

import json
import math

import numpy as np
import pytest

from racer.envs import RaceConfig, TerminationConfig, TorcsEnvConfig
from racer.envs.torcs.paths import torcs_paths
from racer.envs.torcs_lane import TorcsLane
from racer.laps import attempt_race, drive, lane_commands, lane_steps
from racer.teacher.planner import FIELDS, PLANNER_SPACE, Planner, PlannerParams
from racer.evaluation.report import model_corners
from racer.teacher.practice import practise, trouble_spots
from racer.track import CarLimits, CarModel, TrackModel, racing_line, speed_profile
from racer.warmup import track_and_car, track_model
from racer.track.plan import G, line_curvature
from track_truth import curvature_profile


def circle_model(radius=100.0, width=12.0, step=2.0) -> TrackModel:
    n = int(round(2 * math.pi * radius / step))
    length = n * step
    return TrackModel("test/circle", length, step, np.full(n, 2 * math.pi / length), np.full(n, width))


def oval_model(straight=300.0, radius=60.0, width=12.0, step=2.0) -> TrackModel:
    """Two straights joined by two half circles, turning left."""
    arc = math.pi * radius
    pieces = [(straight, 0.0), (arc, 1 / radius), (straight, 0.0), (arc, 1 / radius)]
    length = sum(p[0] for p in pieces)
    n = int(round(length / step))
    s = np.arange(n) * (length / n)
    kappa = np.zeros(n)
    start = 0.0
    for lg, k in pieces:
        kappa[(s >= start) & (s < start + lg)] = k
        start += lg
    return TrackModel("test/oval", length, length / n, kappa, np.full(n, width))


def test_speed_profile_on_a_circle_is_the_grip_limit_and_on_an_oval_respects_accel_and_braking():
    car = CarLimits(grip=1.5, downforce=0.002, accel=10.0, top_speed=80.0, brake=0.8)
    circle = circle_model()
    v = speed_profile(circle.curvature, circle.step, car)
    k = circle.curvature[0]
    assert v == pytest.approx(np.full_like(v, math.sqrt(car.grip * G / (k - car.grip * car.downforce))))
    oval = oval_model()
    v = speed_profile(oval.curvature, oval.step, car)
    dv2 = np.diff(np.concatenate([v, v[:1]]) ** 2)
    assert v.max() <= car.top_speed + 1e-9 and v.min() > 10
    assert dv2.max() <= 2 * car.accel * oval.step + 1e-6  # never more than the engine gives
    assert -dv2.min() <= 2 * car.brake * car.grip * (G + car.downforce * v.max() ** 2) * oval.step + 1e-6
    assert v[np.argmax(oval.s > 290)] < v[np.argmax(oval.s > 150)]  # braking before the bend


def test_racing_line_stays_inside_and_straightens_the_bends():
    oval = oval_model()
    line = racing_line(oval, margin=1.0)
    assert np.abs(line).max() <= oval.width[0] / 2 - 1.0 + 1e-6
    k_line, steps = line_curvature(oval, line)
    k_axis, axis_steps = line_curvature(oval, np.zeros_like(line))
    assert np.sum(k_line**2 * steps) < 0.9 * np.sum(k_axis**2 * axis_steps)
    bend = np.argmax(oval.s > 300 + math.pi * 60 / 2)  # the first bend's apex: the line runs inside (left)
    assert line[bend] > 3.0
    assert np.all(racing_line(oval, aggressiveness=0.0) == 0.0)


def test_model_file_round_trip_and_damage(tmp_path):
    model = oval_model()
    path = model.save(tmp_path / "oval.json")
    back = TrackModel.load(path)
    assert back.length == model.length and np.array_equal(back.curvature, model.curvature)
    x, y = back.centre_line()
    assert len(x) == len(model.curvature) and abs(x[0]) < 1e-9
    data = json.loads(path.read_text())
    data["width"] = data["width"][:-3]
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="not a track model of this version"):
        TrackModel.load(path)
    path.write_text("{")
    with pytest.raises(ValueError, match="not a racer track model"):
        TrackModel.load(path)


#: a hand-made car model (a single-seater's numbers) for the planner's unit tests
CAR = CarModel(car="test", rev_limit=18000.0, ratios=(17.5, 13.0, 10.3, 8.4, 7.6, 6.9), wheel_radius=0.3,
               driven="rear", grip=2.0, downforce=0.004, accel=15.0, steer_gain=0.125)  # fmt: skip


def test_planner_parameters_are_checked(tmp_path):
    with pytest.raises(ValueError, match="outside its bounds"):
        PlannerParams({"grip_scale": 9.0})
    with pytest.raises(ValueError, match="unknown planner parameters"):
        PlannerParams({"gripp": 1.0})
    with pytest.raises(ValueError, match=r"\['grip'\] are now shares of the car model's measured limits"):
        PlannerParams({"grip": 2.0})  # a parameter file of before the car model
    path = tmp_path / "p.json"
    PlannerParams({"grip_scale": 1.2}).save(path)
    assert PlannerParams.load(path).grip_scale == 1.2 and set(PLANNER_SPACE) >= set(json.loads(path.read_text()))
    limits = PlannerParams({"grip_scale": 1.2, "top_speed_scale": 0.9}).limits(CAR)
    assert limits.grip == pytest.approx(2.4) and limits.top_speed == pytest.approx(0.9 * CAR.top_speed / 3.6)


@pytest.mark.torcs
def test_warmup_lap_models_the_track_and_the_planner_laps_it_cleanly(tmp_path, port):
    """corkscrew: the model's length is TORCS's, its curvature follows the XML's segments (correlation >= 0.9,
    one full turn), and the planner with its default parameters laps the track with no damage and no time off
    it (85.80 s here; the hand-set teacher 96.83 s)."""
    race = RaceConfig(track="corkscrew")
    model, warmup = track_model(race, port, cache=tmp_path)
    assert warmup is not None and warmup.path.is_file()
    _, car, none = track_and_car(race, port, cache=tmp_path)  # the same warm-up built the car's model
    assert none is None and car.car == "car1-ow1" and car.top_gear == 7
    again, none = track_model(race, port, cache=tmp_path)
    assert none is None and np.array_equal(again.curvature, model.curvature)  # cached
    _, kappa, length = curvature_profile(torcs_paths().datadir / "tracks/road/corkscrew/corkscrew.xml", step=model.step)
    assert model.length == pytest.approx(length, abs=0.5)
    truth = np.convolve(np.concatenate([kappa[-5:], kappa, kappa[:5]]), np.ones(5) / 5, "same")[5:-5]
    n = min(len(truth), len(model.curvature))
    assert np.corrcoef(model.curvature[:n], truth[:n])[0, 1] >= 0.9
    assert abs(model.curvature.sum() * model.step) == pytest.approx(2 * math.pi, rel=1e-6)
    assert np.median(model.width) == pytest.approx(12.0, abs=0.5)  # corkscrew's main track is 12 m wide

    planner = Planner(model, car)
    env = TorcsEnvConfig(race=attempt_race(RaceConfig(track="corkscrew")), port=port,
                         termination=TerminationConfig.clean_laps(max_ticks=8000))  # fmt: skip
    lane = TorcsLane(env, port)
    try:
        result = drive(lane_steps(lane, lane_commands(planner.act, planner.aids, FIELDS)), laps=1)
    finally:
        lane.close()
    assert result.complete and result.damage == 0, result
    assert result.first_lap < 90.0


@pytest.mark.torcs
def test_evaluate_policy_planner_warms_up_apart_and_draws_the_map(tmp_path, port):
    """python -m racer.evaluate policy=planner with the shipped parameters: the warm-up is reported apart from the
    scored standing-start lap, which is clean; map.png is drawn from the model; a second run reuses the model."""
    import subprocess
    import sys

    def evaluate(out):
        cmd = [sys.executable, "-m", "racer.evaluate", "policy=planner", f"planner.cache={tmp_path / 'tracks'}",
               f"hydra.run.dir={out}", f"env.port={port}", "env.timeout_us=0"]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        return proc.stdout, json.loads((out / "summary.json").read_text())

    out, summary = evaluate(tmp_path / "first")
    assert "from a warm-up lap of" in out and summary["warmup"]["ticks"] > 3000
    practice = summary["practice"]  # reported apart, and the scored lap drives the best practice lap's plan again
    assert 1 <= practice["laps"] <= 8 and summary["laps"][0]["time"] == practice["lap_times"][practice["kept"]]
    assert summary["outcome"] == "complete" and summary["laps"][0]["damage"] == 0
    assert summary["laps"][0]["off_track_time"] == 0 and summary["laps"][0]["time"] < 85.0
    assert "map.png" in summary["plots"] and (tmp_path / "first" / "map.png").stat().st_size > 10_000
    corners = summary["corners"]  # the model's corners: corkscrew's hairpin and the corkscrew itself among them
    assert len(corners) >= 8 and all(c["radius"] is not None for c in corners) and min(c["radius"] for c in corners) < 30
    out, again = evaluate(tmp_path / "second")
    assert "cached" in out and again["warmup"] is None and again["laps"][0]["time"] == summary["laps"][0]["time"]


def test_trouble_spots_split_hard_from_soft_and_slow_down_lowers_only_around_them():
    s = np.arange(0.0, 100.0, 10.0)
    pos = np.array([0, 0.95, 0.95, 0, 0, 1.2, 0, 0, 0, 0])
    error = np.array([0, 0, 0, 0, 0, 0, 0, 2.0, 2.0, 0])
    damage = np.array([0, 0, 0, 0, 0, 0, 0, 0, 0, 3.0])
    hard, soft = trouble_spots(s, pos, error, damage, complete=True)
    assert hard == [50.0, 90.0] and soft == [10.0, 70.0]  # off the track and damage; near the edge and off the line
    assert trouble_spots(s, np.zeros(10), np.zeros(10), np.zeros(10), complete=False)[0] == [90.0]  # stopped short
    slide = np.array([0, 0, 0, 0, -25.0, 0, 0, 0, 19.0, 0])  # deg of slip angle
    assert trouble_spots(s, pos, error, damage, True, slide=slide)[1] == [10.0, 70.0]  # slides not looked at
    assert trouble_spots(s, pos, error, damage, True, slide=slide, max_slide=20.0) == ([50.0, 90.0], [10.0, 40.0, 70.0])
    model = TrackModel(name="road/oval", length=400.0, step=2.0, curvature=np.full(200, 2 * math.pi / 400.0),
                       width=np.full(200, 12.0))  # fmt: skip
    planner = Planner(model, CAR, PlannerParams({"margin": 5.0}))
    before = planner.speed.copy()
    planner.slow_down([100.0], factor=0.81, before=20.0, after=10.0)
    window = (model.s >= 80.0) & (model.s <= 110.0)
    assert np.allclose(planner.speed[window], before[window] * 0.9)  # a circle: the grip limit everywhere
    assert np.allclose(planner.scale[window], 0.81) and (planner.scale[~window] == 1.0).all()
    assert (planner.speed <= before + 1e-9).all()
    with pytest.raises(ValueError, match="practice_slide=-1"):
        practise(planner, None, 0, 1, max_slide=-1)


def test_model_corners_are_the_stretches_tighter_than_the_radius():
    k = np.zeros(300)
    k[50:90] = 1 / 50.0  # 80 m of a 50 m radius left
    k[150:160] = -1 / 100.0  # 20 m of a 100 m radius right
    k[200:203] = 1 / 20.0  # too short to count
    model = TrackModel(name="road/t", length=600.0, step=2.0, curvature=k, width=np.full(300, 12.0))
    assert model_corners(model) == [(100.0, 178.0, 50.0), (300.0, 318.0, 100.0)]


def test_max_slip_bounds_the_steering_at_the_grips_tightest_turn():
    model = TrackModel(name="road/oval", length=400.0, step=2.0, curvature=np.full(200, 2 * math.pi / 400.0),
                       width=np.full(200, 12.0))  # fmt: skip
    scr = {"speedX": np.array([200.0]), "angle": np.array([0.5]), "trackPos": np.array([0.0]),
           "distFromStart": np.array([10.0])}  # fmt: skip
    params = PlannerParams({"max_slip": 0.02})
    planner = Planner(model, CAR, params)
    lock = params.steer_scale * CAR.steer_gain * params.wheelbase  # rad at full command
    assert planner._lock == pytest.approx(lock)
    steer = float(planner.act(scr)[0])
    v = 200.0 / 3.6
    bound = math.atan(params.wheelbase * CAR.grip * (9.81 + CAR.downforce * v * v) / (v * v)) + 0.02
    assert 0 < steer * lock <= bound + 1e-6
    free = float(Planner(model, CAR, PlannerParams()).act(scr)[0])  # max_slip 1.5: no bound here
    assert free * lock > bound + 0.1


def test_the_cache_keys_a_model_by_the_car_and_the_warmups_speed_cap(tmp_path):
    from racer.warmup import car_path, model_path

    race = RaceConfig(track="dirt-1", category="dirt", car="p406")
    assert model_path(race, tmp_path).name == "dirt-dirt-1.p406.json"  # the default cap, 120 km/h
    assert car_path(race, tmp_path).name == "dirt-dirt-1.p406.car.json"
    assert model_path(race, tmp_path, 80.0).name == "dirt-dirt-1.p406@80kmh.json"
    assert car_path(race, tmp_path, 67.5).name == "dirt-dirt-1.p406@67.5kmh.car.json"


def test_the_planner_forgets_the_last_episodes_traffic_when_a_new_one_starts():
    from racer.protocol import OPPONENT_RANGE

    model = TrackModel(name="road/oval", length=400.0, step=2.0, curvature=np.full(200, 2 * math.pi / 400.0),
                       width=np.full(200, 12.0))  # fmt: skip
    planner = Planner(model, CAR)
    def tick(raced, gap):  # a car ``gap`` m ahead in the path
        ahead = np.full(36, OPPONENT_RANGE)
        ahead[18] = gap
        return {"speedX": np.array([100.0]), "angle": np.zeros(1), "trackPos": np.zeros(1),
                "distFromStart": np.array([raced % 400.0]), "distRaced": np.array([raced]), "opponents": ahead}

    planner.act(tick(1000.0, 15.0))
    planner.act(tick(1000.5, 14.8))
    assert planner.traffic._closing > 0.0  # it gains on that car
    planner.act(tick(1000.4, 14.6))  # reversing a little: the same episode
    assert planner.traffic._closing > 0.0
    planner.act(tick(0.0, 14.4))  # the next race's grid: that car is another one
    assert planner.traffic._closing == 0.0


def test_the_next_bend_is_the_side_of_the_first_corner_past_a_point():
    left = oval_model()  # 300 m straights from 0 m and from 488 m, then half circles to the left (the line bends
    # from about 275 m and 775 m)
    mirrored = TrackModel("test/mirrored", left.length, left.step, -left.curvature, left.width)
    for model, side in ((left, 1), (mirrored, -1)):
        planner = Planner(model, CAR)
        assert planner.next_bend(100.0) == planner.next_bend(600.0) == side
        assert planner.next_bend(100.0, reach=150.0) == 0  # the line runs straight from 50 m to 250 m
