"""The experiment scripts: their shared helpers, and one whole experiment on real TORCS (the gear schedule)."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import common  # noqa: E402
from common import mean_std, number, publish, write_comparison, write_table  # noqa: E402


def test_table_helpers(tmp_path):
    assert mean_std([1.0, 3.0]) == (2.0, pytest.approx(math.sqrt(2.0)))
    assert mean_std([5.0]) == (5.0, 0.0) and all(math.isnan(v) for v in mean_std([]))
    assert number("") is None and number("84.5") == 84.5
    md = write_table([{"a": 1, "b": 0.123456, "c": None}, {"a": 2, "b": math.nan, "c": "x"}], tmp_path, "t", "T")
    assert "| 1 | 0.12346 |  |" in md and "| 2 |  | x |" in md
    assert (tmp_path / "t.md").read_text() == md
    assert common.read_table(tmp_path / "t.md") == [{"a": "1", "b": "0.12346", "c": ""}, {"a": "2", "b": "", "c": "x"}]
    assert [r["a"] for r in csv.DictReader((tmp_path / "t.csv").open())] == ["1", "2"]
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_a_job_knows_its_folder_when_made(tmp_path):
    """A job's folder is ``out/NAME`` from the start: a job built on another's outputs (an evaluation of a
    training run) names the right files before anything ran, and only jobs with their done.json are finished."""
    from types import SimpleNamespace

    import cil_injection

    args = SimpleNamespace(out=tmp_path, track="corkscrew", practice=1, demo_steps=10, iterations=1,
                           steps_per_iter=10, epochs=1)  # fmt: skip
    train = cil_injection.train_job("early", 0, args)
    evaluation = cil_injection.eval_job(train, 3, args)
    assert train.folder == tmp_path / "early-seed0" and evaluation.folder == tmp_path / "early-seed0-episode3"
    assert f"checkpoint={tmp_path / 'early-seed0' / 'student.pt'}" in evaluation.overrides
    assert common.finished([train, evaluation]) == []
    evaluation.folder.mkdir()
    (evaluation.folder / "done.json").write_text("{}")
    assert common.finished([train, evaluation]) == [evaluation]


def test_a_failed_job_stops_the_experiment(tmp_path):
    """The first job that fails ends run_jobs with its log's end; the jobs after it do not start."""
    jobs = [common.Job(tmp_path, name, "racer.no_such_module") for name in ("first", "second")]
    failed = r"(?s)^error: \[first\] failed \(exit 1\).*No module named racer.no_such_module"
    with pytest.raises(SystemExit, match=failed):
        common.run_jobs(jobs, port=3990)
    assert (tmp_path / "first" / "stdout.log").is_file() and not (tmp_path / "second").exists()


def test_published_tables_are_the_experiments_own(tmp_path, monkeypatch):
    """--publish NAME copies each table, headed by the command that made it, to where the docs include it."""
    monkeypatch.setattr(common, "PUBLISHED", tmp_path / "docs")
    monkeypatch.setattr(sys, "argv", ["experiments/track_laps.py", "planner", "--tracks", "dirt-1,dirt-3"])
    md = write_table([{"track": "dirt-1", "lap": 36.89}], tmp_path / "out", "track_laps", "Laps")
    assert "Written by `python experiments/track_laps.py planner --tracks dirt-1,dirt-3` on " in md
    publish(tmp_path / "out", "dirt")
    assert (tmp_path / "docs" / "dirt" / "track_laps.md").read_text() == md
    publish(tmp_path / "out", None)  # not asked: nothing more
    assert [p.name for p in (tmp_path / "docs").rglob("*.md")] == ["track_laps.md"]
    with pytest.raises(SystemExit, match="^error: --publish '../x'"):
        publish(tmp_path / "out", "../x")


def test_comparison_table_of_an_experiment(tmp_path):
    md = write_comparison({"dagger": [84.1, 84.6, 85.0], "da_rb": [85.2, 85.9, 85.5], "none": []}, tmp_path, "s", "S", "lap_s")
    rows = {r["method"]: r for r in csv.DictReader((tmp_path / "s.csv").open())}
    assert set(rows) == {"dagger", "da_rb"}  # a method without results is left out
    assert float(rows["da_rb"]["diff"]) == pytest.approx(85.5333 - 84.5667, abs=1e-3)
    assert 0 < float(rows["da_rb"]["welch_p_holm"]) < 1 and rows["dagger"]["welch_p"] == ""
    assert md.startswith("**S**\n\nWritten by `python experiments/") and "IQM 95% CI" in md
    assert "nothing" not in md and "no method" in write_comparison({"a": []}, tmp_path, "e", "E", "x")


def test_ppo_distributions_from_frames_runs_the_camera_preset_and_reads_grad_cams_deviance(tmp_path):
    from types import SimpleNamespace

    import ppo_distributions as pd

    def args(camera: bool, stop_at_lap: bool) -> SimpleNamespace:
        return SimpleNamespace(camera=camera, steps=1000, eval_every=500, stop_at_lap=stop_at_lap, out=tmp_path)

    job = pd.train_job("beta", 2, args(camera=True, stop_at_lap=False))
    assert job.name == "camera-beta-seed2" and job.overrides[0] == "+exp=ppo_steer_camera"
    assert "loss.stop_at_lap=true" not in job.overrides
    vector = pd.train_job("beta", 2, args(camera=False, stop_at_lap=False))
    assert vector.name == "beta-seed2" and vector.overrides[0] == "+exp=ppo_steer"  # never each other's folder
    to_lap = pd.train_job("beta", 2, args(camera=True, stop_at_lap=True))
    assert to_lap.name == "camera-beta-seed2-to-lap" and "loss.stop_at_lap=true" in to_lap.overrides
    trained, explained = common.Job(tmp_path, "run", "racer.train"), common.Job(tmp_path, "explain", "racer.explain")
    run, attempt = trained.folder, explained.folder
    run.mkdir(), attempt.mkdir()
    (run / "evals.csv").write_text("env_steps,lap_time,distance\n500,,813.0\n1000,221.5,3610.2\n")
    (run / "episodes.csv").write_text("env_steps,return\n400,10.0\n950,30.0\n")
    (run / "metrics.csv").write_text("env_steps,loss_critic\n512,1.0\n1024,0.5\n")  # stopped at 1,024 steps
    (attempt / "gradcam.csv").write_text("tick,deviance\n0,1.0\n1,nan\n2,4.0\n")
    (attempt / "deviance.csv").write_text("tick,deviance\n0,50.0\n")  # the beams': not a camera run's
    row = pd.summarise("beta", 2, trained, explained, camera=True)
    assert row["median_deviance_px"] == 2.5 and "median_deviance_deg" not in row
    assert row["first_eval_lap_steps"] == 1000 and row["clean_evals"] == "1/2" and row["late_mean_return"] == 30.0
    assert row["first_training_lap_steps"] is None and row["steps"] == 1024  # no laps.csv: none in its 1,024 steps
    assert row["furthest_eval_m"] == 3610.2
    assert list(row) == [*pd.RUN_COLUMNS, "median_deviance_px"]  # the columns --runs-from checks
    row = pd.summarise("beta", 2, trained, explained)
    assert row["median_deviance_deg"] == 50.0


def test_ppo_distributions_takes_runs_trained_elsewhere_from_their_table(tmp_path, monkeypatch, capsys):
    """--runs-from: the rows of an earlier per-run table (its .csv, or the .md --publish copies) join the tables
    as they stand there, typed as summarise's; those runs are not run; a table of other columns is refused."""
    import ppo_distributions as pd

    rows = [{"head": h, "seed": s, "steps": 61440 + s, "first_training_lap_steps": None,
             "first_eval_lap_steps": 61440 + s if h == "beta" else None, "clean_evals": "1/7",
             "last_eval_lap_s": 221.35, "furthest_eval_m": 3618.4123, "late_mean_return": 615.59,
             "median_deviance_px": 12.836} for h in ("beta", "normal") for s in (0, 1, 2)]  # fmt: skip
    write_table(rows, tmp_path / "earlier", "ppo_distributions_camera", "Earlier")
    by_csv = pd.carried_runs(tmp_path / "earlier" / "ppo_distributions_camera.csv", camera=True)
    assert by_csv[("beta", 2)] == rows[2] and by_csv[("normal", 0)]["first_eval_lap_steps"] is None
    by_md = pd.carried_runs(tmp_path / "earlier" / "ppo_distributions_camera.md", camera=True)
    assert by_md[("beta", 1)] == {**rows[1], "furthest_eval_m": 3618.4}  # 5 significant digits
    with pytest.raises(SystemExit, match="are not the vector task.s per-run table.s"):
        pd.carried_runs(tmp_path / "earlier" / "ppo_distributions_camera.csv", camera=False)
    with pytest.raises(SystemExit, match="no such table"):
        pd.carried_runs(tmp_path / "nothing.md", camera=True)

    out = tmp_path / "out"
    monkeypatch.setattr(sys, "argv", ["ppo_distributions.py", "--camera", "--heads", "beta", "normal", "--seeds",
                                      "0", "1", "2", "--tables-only", "--out", str(out), "--runs-from",
                                      str(tmp_path / "earlier" / "ppo_distributions_camera.md")])  # fmt: skip
    pd.main()
    assert "no plots: every run is from --runs-from" in capsys.readouterr().out
    table = common.read_table(out / "ppo_distributions_camera.md")
    assert [(r["head"], r["seed"]) for r in table] == [(r["head"], str(r["seed"])) for r in rows]
    assert "(6 of them from --runs-from)" in (out / "ppo_distributions_camera.md").read_text()
    steps = {r["method"]: r for r in common.read_table(out / "ppo_distributions_camera_first_eval_lap_steps.csv")}
    assert float(steps["beta"]["IQM"]) == 61441 and float(steps["normal"]["IQM"]) == 61441  # no lap: its steps
    assert not list(out.glob("*.png"))


def test_ppo_distributions_tables_only_keeps_the_runs_trained_and_explained(tmp_path, capsys):
    from types import SimpleNamespace

    import ppo_distributions as pd

    args = SimpleNamespace(camera=True, steps=1000, eval_every=500, stop_at_lap=True, explain_ticks=10, out=tmp_path)
    runs = {}
    for head in ("beta", "normal"):
        trained = [pd.train_job(head, s, args) for s in (0, 1)]
        runs[head] = [(s, t, pd.explain_job(t, args)) for s, t in zip((0, 1), trained)]
    with pytest.raises(SystemExit, match="no run is trained and explained in"):
        pd.done_runs(runs, tmp_path)
    capsys.readouterr()
    for name in ("camera-beta-seed1-to-lap", "camera-beta-seed1-to-lap-explain", "camera-normal-seed0-to-lap"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "done.json").write_text("{}")
    done = pd.done_runs(runs, tmp_path)
    assert list(done) == ["beta"] and [(s, t.folder, e.folder) for s, t, e in done["beta"]] == [
        (1, tmp_path / "camera-beta-seed1-to-lap", tmp_path / "camera-beta-seed1-to-lap-explain")]
    assert f"run={tmp_path / 'camera-beta-seed1-to-lap'}" in done["beta"][0][2].overrides  # explains its own run
    left_out = capsys.readouterr().out
    assert "camera-normal-seed0-to-lap" in left_out and "camera-beta-seed0-to-lap," in left_out  # trained, not explained
    assert "camera-beta-seed1-to-lap" not in left_out


@pytest.mark.torcs
def test_gear_schedule_experiment_finds_the_short_shift_cost_and_resumes(tmp_path, port):
    cmd = [sys.executable, str(ROOT / "experiments" / "gear_schedule.py"), f"--out={tmp_path}", f"--port={port}"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    rows = {r["upshift_rpm"]: r for r in csv.DictReader((tmp_path / "gear_schedule.csv").open())}
    short, proper = rows["8200"], rows["17800"]
    assert short["outcome"] == proper["outcome"] == "complete"
    assert float(short["first_lap_s"]) > float(proper["first_lap_s"]) + 2  # short-shifting costs seconds
    assert float(short["top_speed_kmh"]) < float(proper["top_speed_kmh"])
    assert (tmp_path / "gear_schedule.png").stat().st_size > 10_000
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert again.returncode == 0 and "3 of 3 runs already done" in again.stdout


@pytest.mark.torcs
def test_a_stopped_training_run_goes_on_from_its_checkpoint(tmp_path, port):
    """A racer.train run without done.json but with a checkpoint (an experiment stopped after it) is resumed on
    the rerun, not started anew: its steps go on from the checkpoint's and its log keeps the first part."""
    steps = ("+exp=ppo_steer", "loss.frames_per_batch=512", "loss.epochs=1", "eval_every=0", "checkpoint_every=512")
    common.run_jobs([common.Job(tmp_path, "run", "racer.train", (*steps, "total_steps=512"))], port)
    (tmp_path / "run" / "done.json").unlink()  # as if the experiment had been stopped after the checkpoint
    job = common.Job(tmp_path, "run", "racer.train", (*steps, "total_steps=1024"))
    assert common.resumable(job)
    assert not common.resumable(common.Job(tmp_path, "run", "racer.explain"))
    common.run_jobs([job], port)
    metrics = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    assert [int(r["env_steps"]) for r in metrics] == [512, 1024]
    log = (tmp_path / "run" / "stdout.log").read_text()
    assert log.count("done: ") == 2 and f"resumed {tmp_path / 'run'} at 512 steps" in log
    done = json.loads((tmp_path / "run" / "done.json").read_text())
    assert f"resume={tmp_path / 'run'}" in done["command"]
    assert 0 < done["resumed_after_minutes"] < done["minutes"]  # the first part's minutes are counted too


@pytest.mark.torcs
def test_sb3_baseline_runs_both_sides_on_one_task_and_resumes(tmp_path, port):
    cmd = [sys.executable, str(ROOT / "experiments" / "sb3_baseline.py"), f"--out={tmp_path}", f"--port={port}",
           "--steps=300", "--seeds", "0"]  # fmt: skip
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    rows = {r["side"]: r for r in csv.DictReader((tmp_path / "sb3_baseline.csv").open())}
    assert set(rows) == {"SB3", "racer"}
    for side, row in rows.items():
        assert row["clean_evals"].endswith("/3") and float(row["steps_per_s"]) > 0, side  # before, 1, the final
        episodes = list(csv.DictReader((tmp_path / f"{side.lower()}-seed0" / "episodes.csv").open()))
        assert episodes and all(float(e["wall_s"]) > 0 for e in episodes)  # the wall-time curve's x
    assert int(rows["racer"]["updates"]) == 300 - 256 + 1 and int(rows["SB3"]["updates"]) == 300 - 30
    assert "racer / SB3 = " in first.stdout and (tmp_path / "sb3_baseline.png").stat().st_size > 10_000
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert again.returncode == 0 and "2 of 2 runs already done" in again.stdout


@pytest.mark.torcs
def test_track_laps_tables_each_policy_on_each_track(tmp_path, port):
    """experiments/track_laps.py: one racer.evaluate per policy and track, a row per track and the clean-lap count."""
    from racer.models import Student

    Student().save(tmp_path / "untrained.pt")
    cmd = [sys.executable, str(ROOT / "experiments" / "track_laps.py"), f"a={tmp_path / 'untrained.pt'}",
           f"b={tmp_path / 'untrained.pt'}", "--tracks=corkscrew", "--max-ticks=60", f"--out={tmp_path / 'out'}",
           f"--port={port}", "--parallel=1"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rows = list(csv.DictReader((tmp_path / "out" / "track_laps.csv").open()))
    assert [r["track"] for r in rows] == ["corkscrew", "clean laps"]
    assert rows[0]["a lap"] == "" and rows[1]["a lap"] == "0 clean of 1" and rows[1]["b lap"] == "0 clean of 1"
    assert rows[0]["robot lap"] == "74.37" and rows[0]["robot"] == "olethros 1"  # experiments/data/robot_laps.json
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)  # every lap done: skipped
    assert again.returncode == 0 and "2 of 2 runs already done" in again.stdout
