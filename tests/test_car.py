"""The car model: what a warm-up lap learns of the car (gearbox, rev limit, grip), the warm-up that finds it,
and its failures as messages."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from racer.envs import RaceConfig, TerminationConfig, TorcsEnvConfig
from racer import protocol
from racer.envs.torcs.paths import torcs_paths
from racer.envs.torcs_lane import TorcsLane
from racer.errors import exit_on_error
from racer.laps import attempt_race, drive, lane_commands, lane_steps
from racer.teacher.planner import FIELDS, Planner, PlannerParams
from racer.track import CarModel, fit_car_model
from racer.warmup import track_and_car
from racer.track.car import CarLog, GearProbe
from racer.warmup.lap import WarmupFailed, warmup_with_retries
from conftest import ROOT

GEAR = protocol.SENSOR_SLICES["gear"].start
RECORDED = ROOT / "tests" / "data" / "warmup-car1-ow1-corkscrew.npz"  # car1-ow1's warm-up lap of corkscrew


def car_xml(car: str) -> tuple[list[float], float]:
    """(overall forward gear ratios, rev limiter rpm) from the car's own file in the TORCS install."""
    root = ET.parse(torcs_paths().datadir / "cars" / car / f"{car}.xml").getroot()

    def section(node, name):
        return next(s for s in node.iter("section") if s.get("name") == name)

    def num(node, name):
        return float(next(a for a in node.findall("attnum") if a.get("name") == name).get("val"))

    gears = section(section(root, "Gearbox"), "gears")
    forward = [num(g, "ratio") for g in gears.findall("section") if g.get("name") != "r"]
    diffs = [s for s in root.iter("section") if s.get("name") in ("Rear Differential", "Front Differential")]
    final = max(num(d, "ratio") for d in diffs if d.find("attnum[@name='ratio']") is not None)
    return [r * final for r in forward], num(section(root, "Engine"), "revs limiter")


def recorded_log() -> CarLog:
    z = np.load(RECORDED)
    return CarLog(**{k: z[k].astype(np.float64) if z[k].dtype.kind == "f" else z[k] for k in z.files})


def test_the_car_model_of_a_recorded_warmup_recovers_the_cars_gearbox_from_its_xml(tmp_path):
    model = fit_car_model(recorded_log(), "car1-ow1")
    ratios, limiter = car_xml("car1-ow1")
    assert model.top_gear == len(ratios) == 7
    assert np.allclose(model.ratios, ratios, rtol=0.03), (model.ratios, ratios)
    assert model.rev_limit == pytest.approx(limiter, rel=0.03) and model.driven == "rear"
    assert 0.25 < model.wheel_radius < 0.35 and 1.5 < model.grip < 3.0 and model.accel > 5.0
    aids = model.aids(PlannerParams().aids())  # the gearbox shifts on the measured limit, up to the top gear
    assert aids.max_gear == 7 and aids.upshift_rpm < model.rev_limit and aids.downshift_rpm < aids.upshift_rpm
    path = model.save(tmp_path / "car.json")
    assert CarModel.load(path) == model
    path.write_text('{"format": 1, "car": "x"}')
    with pytest.raises(ValueError, match="car model .* is damaged or stale"):
        CarModel.load(path)


def test_a_log_without_a_brake_test_names_what_is_missing():
    log = recorded_log()
    log.braking_test[:] = False
    with pytest.raises(ValueError, match="brake test did not run"):
        fit_car_model(log, "car1-ow1")


def test_the_gear_probe_waits_for_the_limiter_and_then_sweeps_up():
    probe = GearProbe()
    assert probe(0, 5000.0, 0.0, 1.0) == 1  # neutral on the grid: first gear
    for _ in range(30):  # engaged but bogged down at idle: level, yet no limiter
        assert probe(1, 5000.0, 1.0, 1.0) == 1
    assert probe.limit is None
    for _ in range(30):  # at the limiter, full throttle
        probe(1, 18700.0, 30.0, 1.0)
    assert probe.limit == pytest.approx(18700.0)
    probe = GearProbe()
    probe(0, 5000.0, 0.0, 1.0)
    for _ in range(40):  # first gear at its limiter, long enough to read it
        probe(1, 18700.0, 30.0, 1.0)
    gears = []
    for _ in range(200):  # cruising at 30 m/s: each gear read, then the next, until one does not engage
        gear = gears[-1] if gears else 1
        engaged = min(gear, 3)  # this car has three gears
        rpm = {1: 18000.0, 2: 13000.0, 3: 10000.0}[engaged]
        gears.append(probe(engaged, rpm, 30.0, 0.3))
    assert probe.top == 3 and max(gears) == 4  # asked for a fourth once


def test_a_failed_warmup_is_driven_again_slower_then_named_in_one_line(capsys):
    caps = []

    def drive_once(cap):
        caps.append(cap)
        if cap > 80:
            raise WarmupFailed(f"the warm-up lap did not complete (failed: OFF_TRACK after 900 ticks, 400 m into the lap) at speed_cap {cap:g} km/h")
        return "log"

    said = []
    assert warmup_with_retries(drive_once, "dirt-3", 120.0, say=said.append) == "log"
    assert caps == [120.0, 90.0, 67.5] and len(said) == 2 and "driving the warm-up again at 90 km/h" in said[0]

    @exit_on_error
    def main():
        warmup_with_retries(lambda cap: drive_once(1000.0), "dirt-3", 120.0, say=lambda s: None)

    with pytest.raises(SystemExit) as stop:
        main()
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == 2 and len(err) == 1
    assert err[0].startswith("error: dirt-3: ") and "planner.warmup_speed" in err[0] and "400 m into the lap" in err[0]


@pytest.mark.torcs
def test_a_touring_cars_gearbox_reaches_its_top_gear_on_a_straight(tmp_path, port):
    """p406 (front-wheel drive, 5 gears, a rev limit of 6,500 rpm against car1-ow1's 18,700): the warm-up finds
    its gearbox, and the planner, shifting on it, drives street-1's straights in top gear."""
    race = RaceConfig(track="street-1", car="p406")
    _, car, warmup = track_and_car(race, port, cache=tmp_path)
    ratios, limiter = car_xml("p406")
    assert warmup is not None and car.top_gear == len(ratios) == 5 and car.driven == "front"
    assert np.allclose(car.ratios, ratios, rtol=0.03) and car.rev_limit == pytest.approx(limiter, rel=0.03)
    model, again, none = track_and_car(race, port, cache=tmp_path)
    assert none is None and again == car  # cached beside the track's model
    planner = Planner(model, car, PlannerParams.named(None))
    env = TorcsEnvConfig(race=attempt_race(race), port=port, termination=TerminationConfig(max_ticks=7000))
    gears = []
    lane = TorcsLane(env, port)
    try:
        drive(lane_steps(lane, lane_commands(planner.act, planner.aids, FIELDS)), laps=1,
              on_tick=lambda step: gears.append(int(step.data.obs[GEAR])))  # fmt: skip
    finally:
        lane.close()
    assert max(gears) == 5, sorted(set(gears))
