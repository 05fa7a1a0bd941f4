"""python -m racer.tune on real TORCS: a small study on SQLite (WAL), resumed, with the best parameters exported."""

import multiprocessing as mp
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace

import optuna
import pytest

from racer.teacher import TeacherParams
from racer.envs import EndReason
from racer.laps import LapResult
from racer.tuning.objective import FAILURE, TrialConditions, score, trial_score
from racer.tuning.study import Sampling, best_trial, run_trial, storage

pytestmark = pytest.mark.torcs


def test_failed_trials_score_as_failures_that_still_rank_progress():
    def result(laps, reason, distance):
        return LapResult(wanted=2, laps=laps, end_reason=reason, distance=distance)

    far, near = result([], EndReason.OFF_TRACK, 2400.0), result([], EndReason.STUCK, 50.0)
    assert score(near, "best") > score(far, "best") > 900 and score(far, "best") < FAILURE
    assert score(result([90.0, 85.0], EndReason.NONE, 10000.0), "best") == 85.0
    assert score(result([90.0, 85.0], EndReason.NONE, 10000.0), "first") == 90.0
    # laps completed before a failure still count; the failed lap does not
    assert score(result([88.0], EndReason.OFF_TRACK, 5000.0), "best") == 88.0


def test_damage_costs_its_penalty_and_tracks_weigh_by_length():
    clean = LapResult(wanted=1, laps=[80.0], end_reason=EndReason.NONE, distance=4000.0, track_length=4000.0)
    hit = replace(clean, damage=30.0)
    assert score(hit, "first") == 80.0 and score(hit, "first", damage_penalty=0.1) == pytest.approx(83.0)
    assert trial_score([clean, hit], "first", 0.1) == pytest.approx((20.0 + 83.0 / 4.0) / 2)
    short = replace(clean, laps=[40.0], track_length=2000.0)
    assert trial_score([clean, short], "first") == pytest.approx(20.0)  # s/km: both tracks alike
    with pytest.raises(ValueError, match="damage_penalty=-1"):
        TrialConditions(damage_penalty=-1.0)
    with pytest.raises(ValueError, match="trial.practice_slide=-1"):
        TrialConditions(practice_slide=-1.0)
    with pytest.raises(ValueError, match="sampler='grid'"):
        Sampling("grid")
    with pytest.raises(ValueError, match="sigma0=0"):
        Sampling("cmaes", 0.0)


def test_a_trial_over_cars_races_every_track_with_every_car():
    cond = TrialConditions(tracks=("corkscrew", "street-1"), cars=("car1-ow1", "p406"))
    assert [(r.track, r.car) for r in cond.races()] == [
        ("corkscrew", "car1-ow1"), ("corkscrew", "p406"), ("street-1", "car1-ow1"), ("street-1", "p406")
    ]  # fmt: skip
    assert [(r.track, r.car) for r in TrialConditions(cars=("p406",)).races()] == [("corkscrew", "p406")]


def _params(trial):
    return tuple(sorted(trial.params.items()))


def _finished(trials):
    return [t for t in trials if t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)]


def test_small_study_resumes_and_exports(tmp_path, port):
    db = tmp_path / "study.db"
    best = tmp_path / "best.json"
    args = [sys.executable, "-m", "racer.tune", f"storage=sqlite:///{db}", f"export={best}", f"port={port}", "workers=2",
            "race.laps=1", "trial.score=first", f"hydra.run.dir={tmp_path / 'run'}"]  # fmt: skip
    first = subprocess.run([*args, "n_trials=3"], capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    assert "3 trials in" in first.stdout and "trials/hour" in first.stdout
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    study = optuna.load_study(study_name="racer-teacher", storage=f"sqlite:///{db}")
    assert len(_finished(study.trials)) == len(study.trials) == 3  # two workers, one ticket per trial: no extra
    # trial 0 is the hand-set teacher: a clean standing-start lap under 100 s
    assert study.trials[0].value < 100 and study.trials[0].user_attrs["laps"]
    again = subprocess.run([*args, "n_trials=2"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    trials = optuna.load_study(study_name="racer-teacher", storage=f"sqlite:///{db}").trials
    assert len(_finished(trials)) == len(trials) == 5
    assert len({_params(t) for t in trials}) == 5
    assert TeacherParams.load(best).to_flat().keys() == TeacherParams().to_flat().keys()


def test_resumed_study_continues_the_search(tmp_path, port):
    """Two runs of one worker on one study: the second draws new points (its sampler is seeded from the
    study's size), never the first run's again, and adds exactly n_trials finished trials."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    args = [sys.executable, "-m", "racer.tune", f"storage={url}", f"port={port}", "workers=1", "n_trials=3",
            "race.laps=1", "trial.score=first", f"export={tmp_path / 'best.json'}",
            f"hydra.run.dir={tmp_path / 'run'}"]  # fmt: skip
    sizes = []
    for _ in range(2):
        run = subprocess.run(args, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
        sizes.append(len(_finished(optuna.load_study(study_name="racer-teacher", storage=url).trials)))
    trials = optuna.load_study(study_name="racer-teacher", storage=url).trials
    assert sizes == [3, 6] and len(trials) == 6
    assert len({_params(t) for t in trials}) == 6, "a resumed study repeated parameter sets"


def test_study_on_postgresql_is_shared_and_resumes(tmp_path, port, postgres_url):
    """storage=postgresql://...: two runs (two workers, then one) add to one study on a real server."""
    name = f"racer-pg-{tmp_path.name}"
    args = [sys.executable, "-m", "racer.tune", f"storage={postgres_url}", f"study={name}", f"port={port}",
            "race.laps=1", "trial.score=first", f"export={tmp_path / 'best.json'}", f"hydra.run.dir={tmp_path / 'run'}",
            "start=conf/teacher/hillclimb.json"]  # fmt: skip
    first = subprocess.run([*args, "workers=2", "n_trials=2"], capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    again = subprocess.run([*args, "workers=1", "n_trials=1"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    study = optuna.load_study(study_name=name, storage=postgres_url)
    finished = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(finished) == len(study.trials) == 3  # 2 + 1: one ticket per trial
    assert finished[0].value == pytest.approx(84.768, abs=0.01)  # trial 0: start= (hill-climb)
    assert TeacherParams.load(tmp_path / "best.json").to_flat() == TeacherParams.from_flat(study.best_params).to_flat()


def _running_trials(url, with_worker=False, within=120.0):
    """The study's RUNNING trials (those that recorded their worker, with ``with_worker``), once there are any."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        time.sleep(0.2)
        try:
            study = optuna.load_study(study_name="racer-teacher", storage=url)
        except KeyError:  # the study is not created yet
            continue
        running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
        running = [t for t in running if "worker" in t.user_attrs or not with_worker]
        if running:
            return running
    raise AssertionError(f"no trial started within {within:.0f} s")


def test_trial_of_a_killed_worker_fails_by_heartbeat_and_runs_again(tmp_path, port):
    db = tmp_path / "study.db"
    url = f"sqlite:///{db}"
    args = [sys.executable, "-m", "racer.tune", f"storage={url}", f"port={port}", "workers=1", "race.laps=20",
            "heartbeat.interval=1", "heartbeat.grace=3", f"export={tmp_path / 'best.json'}",
            f"hydra.run.dir={tmp_path / 'run'}"]  # fmt: skip
    proc = subprocess.Popen([*args, "n_trials=5"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # fmt: skip
    try:
        running = _running_trials(url)
        time.sleep(1.0)  # mid-trial: a 20-lap trial outlasts it even at the console race's fastest
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # racer.tune, its worker and TORCS: their own process group
        proc.wait()
    killed = running[0].number
    time.sleep(4.0)  # past the grace period
    again = subprocess.run([*args, "n_trials=1", "race.laps=1", "trial.score=first"], capture_output=True, text=True,
                           timeout=300)  # fmt: skip
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    trials = optuna.load_study(study_name="racer-teacher", storage=url).trials
    assert trials[killed].state == optuna.trial.TrialState.FAIL
    retried = [t for t in trials if t.system_attrs.get("failed_trial") == killed]
    assert retried and retried[0].params == trials[killed].params
    assert retried[0].state == optuna.trial.TrialState.COMPLETE  # this run's trial was the retry
    assert len(trials) == killed + 2  # n_trials=1: the retry, and nothing else


def _children(pid):
    """The child processes of ``pid`` (from /proc)."""
    kids = set()
    for task in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{task}/children") as f:
            kids.update(int(k) for k in f.read().split())
    return kids


def test_trial_of_a_killed_worker_fails_and_runs_again_in_the_same_run(tmp_path, port):
    """SIGKILL one worker (not the run) mid-trial, heartbeat grace left at 60 s: the parent fails the trial
    at once, queues it again, starts a new worker on the port, and the run still delivers n_trials."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    args = [sys.executable, "-m", "racer.tune", f"storage={url}", f"port={port}", "workers=1", "race.laps=3",
            "n_trials=2", f"export={tmp_path / 'best.json'}", f"hydra.run.dir={tmp_path / 'run'}"]  # fmt: skip
    t0 = time.monotonic()
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        running = _running_trials(url, with_worker=True)
        time.sleep(1.0)  # mid-trial: trial 0 is the hand-set teacher's 3 laps (several seconds)
        pid = int(running[0].user_attrs["worker"].rsplit(":", 1)[1])
        assert pid != proc.pid and pid in _children(proc.pid)
        os.kill(pid, signal.SIGKILL)  # the worker only: the run goes on
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the run's own process group (a test that failed)
            proc.wait()
    wall = time.monotonic() - t0
    assert proc.returncode == 0, out[-3000:]
    assert "died (exit code -9)" in out and "2 trials in" in out, out[-3000:]
    trials = optuna.load_study(study_name="racer-teacher", storage=url).trials
    killed = trials[running[0].number]
    assert killed.state == optuna.trial.TrialState.FAIL and killed.user_attrs["failure"] == "worker exited with code -9"
    retried = [t for t in trials if t.system_attrs.get("failed_trial") == killed.number]
    assert len(retried) == 1 and retried[0].params == killed.params
    assert retried[0].state == optuna.trial.TrialState.COMPLETE
    assert int(retried[0].user_attrs["worker"].rsplit(":", 1)[1]) != pid  # run by the new worker
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 2 and len(trials) == 3  # the killed trial, its retry, one more
    print(f"killed worker's run: {wall:.0f} s")


def test_planner_study_over_two_tracks_scores_seconds_per_km_and_exports(tmp_path, port):
    """controller=planner over corkscrew and street-1: each track modelled once (warm-up laps into the given
    cache), the trial's score the mean s/km of its two standing-start laps, the best point exported as
    planner parameters; sampler=cmaes draws its points near the start once the start has finished."""
    from racer.teacher.planner import PLANNER_SPACE, PlannerParams

    db, best, cache = tmp_path / "study.db", tmp_path / "best.json", tmp_path / "tracks"
    args = [sys.executable, "-m", "racer.tune", "controller=planner", "tracks=[corkscrew,street-1]", f"track_cache={cache}",
            f"storage=sqlite:///{db}", f"export={best}", f"port={port}", "workers=1", "race.laps=1", "trial.score=first",
            "n_trials=3", "sampler=cmaes", "sigma0=0.05", "trial.practice=1", f"hydra.run.dir={tmp_path / 'run'}"]  # fmt: skip
    run = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert sorted(p.name for p in cache.iterdir()) == [
        "road-corkscrew.car1-ow1.car.json", "road-corkscrew.car1-ow1.json", "road-street-1.car1-ow1.car.json",
        "road-street-1.car1-ow1.json",
    ]  # each track's model as the car's warm-up built it and, beside it, the car's
    trials = optuna.load_study(study_name="racer-planner", storage=f"sqlite:///{db}").trials
    assert len(_finished(trials)) == len(trials) == 3
    # one worker: trials 1 and 2 start once the start has finished, drawn by CMA-ES from it (the defaults)
    # with a step of 0.05 of each range: none strays far
    for t in trials[1:]:
        assert all(abs(v - PLANNER_SPACE[k][0]) < 0.3 * (PLANNER_SPACE[k][2] - PLANNER_SPACE[k][1]) for k, v in t.params.items())
    first = trials[0]  # the defaults: a clean lap of each track (82.11 s and 83.76 s here)
    assert set(first.user_attrs["laps"]) == {"corkscrew", "street-1"} and all(first.user_attrs["laps"].values())
    assert 15 < first.value < 30  # s per km: 3,608 m in about 82 s is 22.8 s/km
    assert set(PlannerParams.load(best).values) == set(PLANNER_SPACE)


def _claiming_worker(url: str, claim, runs: int) -> None:
    study = optuna.load_study(study_name="race", storage=url)
    store = storage(url)

    def objective(trial):
        x = trial.suggest_float("x", 0.0, 10.0)
        time.sleep(0.05)
        return x

    for _ in range(runs):
        run_trial(study, store, objective, claim, 10)


def test_each_enqueued_trial_is_run_by_exactly_one_worker(tmp_path):
    """The report: two workers on a fresh SQLite study both took the enqueued trial 0. Four workers asking at
    once, over rounds of enqueued points: every point runs once, and no worker samples a point of its own."""
    url = f"sqlite:///{tmp_path / 'race.db'}"
    study = optuna.create_study(study_name="race", storage=url)
    points = [float(i) for i in range(12)]
    for x in points:
        study.enqueue_trial({"x": x})
    ctx = mp.get_context("fork")
    claim = ctx.Lock()
    procs = [ctx.Process(target=_claiming_worker, args=(url, claim, 3)) for _ in range(4)]
    for proc in procs:
        proc.start()
    for proc in procs:
        proc.join(timeout=120)
    assert [proc.exitcode for proc in procs] == [0] * 4
    trials = optuna.load_study(study_name="race", storage=url).trials
    assert sorted(t.params["x"] for t in trials) == points
    assert all(t.state == optuna.trial.TrialState.COMPLETE for t in trials)


def test_the_exported_best_is_never_a_trial_whose_laps_failed():
    study = optuna.create_study()
    for value, failure in ((50.0, "OFF_TRACK"), (80.0, None), (70.0, {"corkscrew": "STUCK"}), (75.0, None)):
        trial = study.ask()
        trial.set_user_attr("failure", failure)
        study.tell(trial, value)
    assert best_trial(study).value == 75.0
    failed = optuna.create_study(study_name="all-failed")
    trial = failed.ask()
    trial.set_user_attr("failure", "OFF_TRACK")
    failed.tell(trial, 50.0)
    with pytest.raises(ValueError, match="no trial of study 'all-failed' completed its laps"):
        best_trial(failed)


def test_a_held_port_is_refused_before_any_trial(tmp_path, port):
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", port + 1))
    try:
        proc = subprocess.run([sys.executable, "-m", "racer.tune", f"storage=sqlite:///{tmp_path / 's.db'}",
                               f"port={port}", "workers=2", "n_trials=2", f"hydra.run.dir={tmp_path / 'run'}"],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
    finally:
        holder.close()
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert f"error: UDP port {port + 1} (worker 2 of 2" in proc.stderr and "port=P" in proc.stderr
    assert "trials/hour" not in proc.stdout and not (tmp_path / "s.db").exists()
