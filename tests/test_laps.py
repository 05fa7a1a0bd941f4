"""The one lap driver (racer.laps): its rules on synthetic ticks, and both sources on real TORCS in-process."""

import pytest
from torchrl.envs import TransformedEnv

from racer.envs import EndReason, RaceConfig, TorcsEnv
from racer.laps import LapResult, Step, attempt_race, drive, env_steps
from racer.teacher import Teacher, TeacherParams
from racer.transforms import DrivingAids
from racer.tuning.objective import FAILURE, TrialConditions, run_trial, score

TUNED = "conf/teacher/hillclimb.json"


def ticks(laps_at=(), end_at=None, reason=EndReason.OFF_TRACK):
    """Synthetic steps: 10 m and 100 km/h more each tick, laps of 50 s at the given ticks."""
    n = 0
    while True:
        n += 1
        yield Step(distance=10.0 * n, speed=100.0 + n, damage=0.0, lap_time=50.0 if n in laps_at else 0.0,
                   reason=reason if n == end_at else EndReason.NONE, stale=1, data=n)  # fmt: skip


def test_drive_stops_at_the_laps_the_end_or_the_tick_limit():
    seen = []
    done = drive(ticks(laps_at=(5, 9)), laps=2, on_tick=lambda s: seen.append(s.data))
    assert done.laps == [50.0, 50.0] and done.complete and done.outcome == "complete"
    assert done.ticks == 9 and seen == list(range(1, 10)) and done.stale_ticks == 9
    assert done.distance == 90.0 and done.top_speed == 109.0 and done.end_reason == EndReason.NONE
    failed = drive(ticks(laps_at=(5,), end_at=7), laps=2)
    assert failed.laps == [50.0] and failed.outcome == "failed: OFF_TRACK" and failed.first_lap == 50.0
    limited = drive(ticks(), laps=1, max_ticks=20)
    assert limited.ticks == 20 and limited.outcome == "tick limit" and limited.first_lap is None
    with pytest.raises(ValueError, match="laps=0"):
        drive(ticks(), laps=0)


def test_attempt_race_adds_one_lap_and_one_race():
    race = attempt_race(RaceConfig(track="alpine-1", laps=3))
    assert (race.track, race.laps, race.races) == ("alpine-1", 4, 1)


@pytest.mark.torcs
def test_lane_and_env_paths_drive_the_same_lap(port):
    """The tuning trial's fast path and the TorchRL path: one result type, the same lap to the millisecond."""
    params, cond = TeacherParams.load(TUNED), TrialConditions(race=RaceConfig(laps=1), score="first")
    lane = run_trial(params, port, cond)
    # the tuned teacher's corkscrew lap: 84.768 s or 84.772 s on the machines seen so far; equal across the paths
    assert isinstance(lane, LapResult) and lane.outcome == "complete" and lane.laps[0] == pytest.approx(84.77, abs=0.05)
    assert lane.distance > 3608 and 240 < lane.top_speed < 260 and lane.stale_ticks == 0
    env = TransformedEnv(TorcsEnv(cond.env_config(port + 1)), DrivingAids(params.aids()))
    hooked = []
    try:
        via_env = drive(env_steps(env, Teacher(params)), laps=1, on_tick=hooked.append)
        assert env.base_env.track_length == pytest.approx(3608.45, abs=0.01)  # corkscrew, as TORCS loads it
    finally:
        env.close()
    assert via_env.laps == lane.laps and via_env.ticks == lane.ticks == len(hooked)
    assert via_env.distance == pytest.approx(lane.distance) and via_env.top_speed == pytest.approx(lane.top_speed)


@pytest.mark.torcs
def test_a_reckless_trial_fails_clean_and_is_ranked_by_progress(port):
    reckless = TeacherParams.from_flat({"apex_coeff": 40.0, "reach_coeff": 800.0, "brake_gain": 0.01})
    result = run_trial(reckless, port, TrialConditions(race=RaceConfig(laps=1), score="first"))
    # the clean-lap rule: the first tick with |trackPos| > 1 ends the attempt
    assert result.laps == [] and result.end_reason == EndReason.OFF_TRACK
    assert score(result, "first") == pytest.approx(FAILURE - result.distance / 100.0)


def test_stale_ticks_note_says_what_the_server_did():
    from racer.evaluation.runner import _stale_note

    assert "reply timeout 10000 us" in _stale_note(3, 10000)
    assert "did not run synchronously" in _stale_note(3, 0)
