"""python -m racer.train on real TORCS: smoke runs of the presets, a killed run resumed, a sweep, the base check."""

import csv
import json
import os
import signal
import subprocess
import tempfile
import sys
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from racer.envs import EndReason
from racer.evaluation.races import selection_key
from racer.laps import LapResult
from racer.models import Student, load_policy, smile_weights
from racer.transforms.observation import ObservationLayout
from racer.teacher.planner import PlannerParams
from racer.training.resolve import resolve
from racer.training.resume import load_train_config
from racer.training.off_policy import OffPolicyTrainer
from racer.transforms import AidsConfig

pytestmark = pytest.mark.torcs
SMALL = ("collector.warmup_steps=150", "replay.size=5000", "logger.log_every=50")


def train(run_dir, port, *overrides, check=True, timeout=300):
    cmd = [sys.executable, "-m", "racer.train", f"hydra.run.dir={run_dir}", f"env.port={port}", *SMALL, *overrides]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def evaluate(out, port, *overrides):
    """``python -m racer.evaluate`` for 100 synchronous ticks into ``out``; returns its summary.json."""
    cmd = [sys.executable, "-m", "racer.evaluate", f"hydra.run.dir={out}", f"env.port={port}", "env.timeout_us=0",
           "env.termination.max_ticks=100", "telemetry.plots=false", *overrides]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads((Path(out) / "summary.json").read_text())


def attempts(laps):
    """Evaluation attempts as OffPolicyTrainer.evaluate gives them: track -> a LapResult with that lap (None: one
    that left the track at 100 m)."""
    return {track: LapResult(1, [lap]) if lap is not None else LapResult(1, distance=100.0, end_reason=EndReason.OFF_TRACK)
            for track, lap in laps.items()}  # fmt: skip


def rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))



def test_sac_trains_and_evaluates_on_a_server_it_did_not_start(tmp_path, port):
    """env.attach: racer.train's episodes and evaluation laps drive the races of an SCR server started apart
    (racer's robot, unpinned, with a race entry for each episode); racer starts no TORCS of its own."""
    from racer.envs import RaceConfig
    from racer.envs.torcs.instance import TorcsInstance

    run = tmp_path / "attached"
    own = lambda: set(Path(tempfile.gettempdir()).glob(f"racer-torcs-{port}-*"))  # noqa: E731  (racer's TORCS here)
    before = own()
    with TorcsInstance(RaceConfig(laps=1, races=12), port=port + 1, timeout_us=0) as server:
        train(run, port, "+exp=sac", "loss.compile=false", "total_steps=300", "checkpoint_every=0",
              "env.termination.max_ticks=120", "eval_every=150", "eval_max_ticks=60",
              f"env.attach=127.0.0.1:{port + 1}", "env.track_length=3608.4463")  # fmt: skip
        assert server.running and server.starts == 1
    episodes, evals = rows(run / "episodes.csv"), rows(run / "evals.csv")
    # at the episode end after 150 steps (240), and the final weights (per-step updates went on to 300)
    assert len(episodes) >= 2 and [int(r["env_steps"]) for r in evals] == [0, 240, 300]
    assert own() <= before  # racer started no TORCS of its own


def test_sac_smoke_run(tmp_path, port):
    """The preset as a user runs it, its gradient step compiled (the other sac runs here set loss.compile=false)."""
    run = tmp_path / "sac"
    train(run, port, "+exp=sac", "total_steps=300", "checkpoint_every=150")
    metrics = rows(run / "metrics.csv")
    assert metrics and {"loss_actor", "loss_qvalue", "alpha", "entropy", "q_mean"} <= set(metrics[0])
    state = torch.load(run / "checkpoint" / "state.pt", weights_only=True)
    assert state["counters"]["env_steps"] == 300 and state["counters"]["updates"] > 0


def test_sac_in_traffic_keeps_the_best_evaluation_by_its_selection_races(tmp_path, port):
    """select_races=2: every evaluation races twice from the last slot on its own TORCS; evals.csv has the
    totals, best_policy.pt the best evaluation's actor and totals, and the checkpoint remembers them."""
    run = tmp_path / "sac"
    train(run, port, "+exp=sac", "loss.compile=false", "+race@race=inferno5", "transforms.stage=2", "total_steps=200",
          "eval_every=200",
          "eval_max_ticks=50", "env.termination.max_ticks=100", "select_races=2", "collector=between_episodes",
          "checkpoint_every=0")  # fmt: skip
    evals = rows(run / "evals.csv")
    assert [int(r["env_steps"]) for r in evals] == [0, 200]
    for r in evals:
        cars = json.loads((run / "selection" / r["env_steps"] / "races.json").read_text())["cars"]
        assert [c["start"] for c in cars] == [6, 6] and int(r["races_finished"]) == 0  # 3 x 50 ticks: no finish
        assert all(c["end_reason"] == "TIME_LIMIT" for c in cars)
        assert float(r["race_damage"]) == round(sum(c["damage"] for c in cars) / 2, 1)
        assert float(r["race_position"]) == sum(c["position"] for c in cars) / 2
    best = min(evals, key=selection_key)  # (the first of equals: a later one must be strictly better)
    saved = torch.load(run / "best_policy.pt", weights_only=True)
    assert saved["env_steps"] == int(best["env_steps"])
    assert saved["selection"]["race_damage"] == float(best["race_damage"])
    state = torch.load(run / "checkpoint" / "state.pt", weights_only=True)
    assert state["best_selection"] == saved["selection"]
    refused = train(tmp_path / "no", port, "+exp=sac", "select_races=2", check=False)
    assert refused.returncode != 0 and "select_races=2" in refused.stderr and "opponents" in refused.stderr


def test_residual_sac_smoke_run_between_episodes(tmp_path, port):
    base = tmp_path / "student.pt"
    Student(aids=AidsConfig(upshift_rpm=17000.0).to_dict()).save(base)
    run = tmp_path / "residual"
    missing = train(run, port, "+exp=residual_sac", f"base={base}", "total_steps=10", check=False)
    assert missing.returncode != 0 and "loss.demo=" in missing.stdout + missing.stderr  # no D_demo: named
    TensorDict(observation=torch.rand(64, 32), batch_size=[64]).memmap_(tmp_path / "dataset")
    train(run, port, "+exp=residual_sac", "loss.compile=false", f"base={base}", "total_steps=450", "env.termination.max_ticks=200", "checkpoint_every=0",
          "eval_every=150", "eval_max_ticks=50")  # fmt: skip
    metrics = rows(run / "metrics.csv")
    assert metrics and float(metrics[-1]["lambda"]) > 0 and float(metrics[-1]["beta_bc"]) > 99
    assert float(metrics[-1]["loss_anchor"]) > 0  # the anchor sees the demonstration states
    episodes = rows(run / "episodes.csv")
    assert episodes  # between-episodes updates run after each episode
    assert all(0.0 <= float(r["end_m"]) < 3700.0 for r in episodes)  # where on corkscrew's lap each one ended
    evals = [int(r["env_steps"]) for r in rows(run / "evals.csv")]
    # one before learning, then only at episode ends, so no training episode is cut short; none at the end (450):
    # no update came after the episode that ended at 400, so the last weights are the ones evaluated there
    assert evals == [0, 200, 400] and set(evals[1:]) <= {int(r["env_steps"]) for r in episodes}
    # the trained run drives racer.evaluate as a deterministic policy, through the base's aids
    summary = evaluate(tmp_path / "eval", port, "policy=run", f"run={run}")
    assert summary["policy"] == f"run {run}" and summary["ticks"] > 0
    assert summary["aids"]["upshift_rpm"] == 17000.0
    # a faster evaluation lap keeps its actor in best_policy.pt; a slower one or none does not replace it
    trainer = OffPolicyTrainer(resolve(load_train_config(run / "config.yaml")), run)
    try:
        trainer.record_evaluation(attempts({"corkscrew": 90.0}))
        kept = {k: v.clone() for k, v in trainer.loss.actor_network_params.flatten_keys(".").items()}
        for p in trainer.loss.actor_network_params.values(True, True):
            p.data.add_(1.0)
        trainer.record_evaluation(attempts({"corkscrew": 95.0}))
        trainer.record_evaluation(attempts({"corkscrew": None}))
    finally:
        trainer.logger.close()
    best = torch.load(run / "best_policy.pt", weights_only=True)
    assert best["lap_time"] == 90.0 and all(torch.equal(best["actor"][k], v) for k, v in kept.items())
    assert evaluate(tmp_path / "eval-best", port, "policy=run", f"run={run}", "run_weights=best")["ticks"] > 0
    # racer.export: the run's policy as one student checkpoint, which racer.evaluate drives as it drives the run
    exported = tmp_path / "driver.pt"
    proc = subprocess.run([sys.executable, "-m", "racer.export", str(run), str(exported)], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    alone = evaluate(tmp_path / "eval-export", port, "policy=checkpoint", f"checkpoint={exported}")
    assert alone["aids"]["upshift_rpm"] == 17000.0 and alone["ticks"] == summary["ticks"]
    assert alone["distance"] == pytest.approx(summary["distance"], abs=0.01)  # the same 100 ticks of driving
    refused = subprocess.run([sys.executable, "-m", "racer.export", str(tmp_path / "nowhere"), str(exported)],
                             capture_output=True, text=True, timeout=120)  # fmt: skip
    assert refused.returncode == 2 and "config.yaml is missing" in refused.stderr


def test_residual_sac_without_base_builds_and_then_reuses_one(tmp_path, port):
    build = ("+exp=residual_sac_smoke", f"base_build.cache={tmp_path / 'bases'}")  # the README's smoke run
    first = train(tmp_path / "r1", port, *build)
    assert "building one by distilling the planner (conf/planner/tuned.json)" in first.stdout
    built = list((tmp_path / "bases").glob("*/student.pt"))
    assert len(built) == 1
    student = Student.load(built[0])
    assert student.aids["tcs_sigma0"] == PlannerParams.named(None).tcs_sigma0  # the shipped planner's aids
    assert list(student.observation.preview) == [10.0, 25.0, 50.0, 75.0, 100.0, 150.0, 200.0]  # its preview
    config = load_train_config(tmp_path / "r1" / "config.yaml")
    assert resolve(config).transforms.observation == student.observation  # the residual reads what the base read
    second = train(tmp_path / "r2", port, *build)
    assert "reusing the cached base" in second.stdout


def test_residual_sac_with_a_missing_base_file_names_the_fix(tmp_path, port):
    proc = train(tmp_path / "nobase", port, "+exp=residual_sac", f"base={tmp_path / 'nope.pt'}", "total_steps=10",
                 check=False)  # fmt: skip
    assert proc.returncode != 0 and "base=PATH" in proc.stdout + proc.stderr


def test_killed_run_resumes_with_its_own_settings_and_no_repeated_rows(tmp_path, port):
    args = (*SMALL, "+exp=sac", "loss.compile=false", "total_steps=700", "checkpoint_every=200")
    whole = tmp_path / "whole"
    train(whole, port, *args)  # the same run, never killed
    run = tmp_path / "killed"
    cmd = [sys.executable, "-m", "racer.train", f"hydra.run.dir={run}", f"env.port={port}", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (run / "checkpoint" / "state.pt").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)  # let it run past the checkpoint and log rows a resume must drop
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # its own process group (the trainer and its TORCS)
        proc.wait()
    saved = torch.load(run / "checkpoint" / "state.pt", weights_only=True)["counters"]
    assert saved["env_steps"] in (200, 400, 600)
    refused = subprocess.run([sys.executable, "-m", "racer.train", f"resume={run}", "replay.size=1000"],
                             capture_output=True, text=True, timeout=120)  # fmt: skip
    assert refused.returncode != 0 and "cannot change on resume" in refused.stderr
    # resume=RUN alone (plus where it runs): the run's own settings from its config.yaml
    out = subprocess.run([sys.executable, "-m", "racer.train", f"resume={run}", f"env.port={port}",
                          f"hydra.run.dir={tmp_path / 'resume-log'}"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert f"resumed {run} at {saved['env_steps']} steps, {saved['env_steps']} transitions" in out.stdout
    final = torch.load(run / "checkpoint" / "state.pt", weights_only=True)["counters"]
    assert final["env_steps"] == 700 and final["updates"] > saved["updates"]
    # every log row once: the loss rows at the uninterrupted run's steps, episodes numbered without repeats
    assert [r["env_steps"] for r in rows(run / "metrics.csv")] == [r["env_steps"] for r in rows(whole / "metrics.csv")]
    for name in ("episodes", "laps", "evals"):
        if (run / f"{name}.csv").exists():
            steps = [int(r["env_steps"]) for r in rows(run / f"{name}.csv")]
            assert steps == sorted(set(steps)), name
    episodes = [int(r["episodes"]) for r in rows(run / "episodes.csv")]
    assert episodes == list(range(1, len(episodes) + 1))


def test_sigterm_stops_a_run_with_its_torcs_and_work_folder(tmp_path, port):
    """SIGTERM to racer.train alone: it exits 143 after closing its TORCS, whose work folder is removed."""
    cmd = [sys.executable, "-m", "racer.train", f"hydra.run.dir={tmp_path / 'sac'}", f"env.port={port}", *SMALL,
           "+exp=sac", "loss.compile=false", "total_steps=100000"]  # fmt: skip
    pattern = f"racer-torcs-{port}-*"
    before = set(Path(tempfile.gettempdir()).glob(pattern))  # (folders of runs killed by SIGKILL elsewhere)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "sac" / "metrics.csv").exists():  # learning: TORCS is up
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.1)
        folders = list(set(Path(tempfile.gettempdir()).glob(pattern)) - before)
        assert len(folders) == 1
        torcs = [p for p in Path("/proc").iterdir() if p.name.isdigit() and str(folders[0]) in _cmdline(p)]
        assert torcs  # the run's TORCS, started with its work folder
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 143 and "stopped by SIGTERM" in err, err[-3000:]
    assert not folders[0].exists()
    assert not any(str(folders[0]) in _cmdline(p) for p in torcs)


LOST_STOP = """
import os, signal, time
from racer.errors import exit_on_error

@exit_on_error
def main():
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
    except SystemExit:  # as tensordict's to_module context does when the stop lands inside it
        raise RuntimeError("Converting a tensordict to boolean value is not permitted")
main()
"""


def test_a_stop_that_a_library_turns_into_another_error_still_exits_143():
    proc = subprocess.run([sys.executable, "-c", LOST_STOP], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 143 and "stopped by SIGTERM" in proc.stderr, proc.stderr[-2000:]


def test_the_work_folder_of_a_sigkilled_run_is_swept_by_the_next_instance(tmp_path, port):
    """SIGKILL leaves racer.train no chance to clean up: its TORCS work folder stays until the next instance,
    which removes the folders whose owner process is gone."""
    from racer.envs.torcs.instance import TorcsInstance

    cmd = [sys.executable, "-m", "racer.train", f"hydra.run.dir={tmp_path / 'sac'}", f"env.port={port}", *SMALL,
           "+exp=sac", "loss.compile=false", "total_steps=100000"]  # fmt: skip
    pattern = f"racer-torcs-{port}-*"
    before = set(Path(tempfile.gettempdir()).glob(pattern))
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "sac" / "metrics.csv").exists():
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.1)
        proc.kill()  # SIGKILL to racer.train alone; its TORCS follows (parent-death signal)
        proc.wait()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    left = set(Path(tempfile.gettempdir()).glob(pattern)) - before
    assert len(left) == 1 and (next(iter(left)) / "owner.pid").read_text() == str(proc.pid)
    TorcsInstance(port=port + 5).close()
    assert not next(iter(left)).exists()


def _cmdline(proc_dir: Path) -> str:
    try:
        return (proc_dir / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:  # gone meanwhile
        return ""


def test_a_killed_distillation_goes_on_after_its_last_stage(tmp_path, port):
    """DAgger killed during its second iteration resumes after the first: the same stages, the same
    students, to the last digit of the validation loss and the millisecond of the laps."""
    args = ("+exp=dagger", "loss.demo_steps=600", "loss.epochs=2", "loss.iterations=2", "loss.steps_per_iter=300",
            "eval_max_ticks=300")  # fmt: skip
    whole = tmp_path / "whole"
    train(whole, port, *args)
    run = tmp_path / "killed"
    cmd = [sys.executable, "-m", "racer.train", f"hydra.run.dir={run}", f"env.port={port}", *SMALL, *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while len(rows(run / "distill.csv") if (run / "distill.csv").exists() else []) < 2:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    out = subprocess.run([sys.executable, "-m", "racer.train", f"resume={run}", f"env.port={port}",
                          f"hydra.run.dir={tmp_path / 'resume-log'}"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "resumed" in out.stdout
    assert rows(run / "distill.csv") == rows(whole / "distill.csv")
    assert sum(int(r["kept"]) for r in rows(run / "distill.csv")) == 1
    a, b = Student.load(whole / "student.pt"), Student.load(run / "student.pt")
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    longer = subprocess.run([sys.executable, "-m", "racer.train", f"resume={run}", f"env.port={port}", "loss=dagger", "loss.iterations=3",
                             f"hydra.run.dir={tmp_path / 'longer-log'}"], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert longer.returncode == 0, longer.stdout[-2000:] + longer.stderr[-2000:]
    assert [r["stage"] for r in rows(run / "distill.csv")] == ["bc", "dagger 1", "dagger 2", "dagger 3"]  # one more


def test_multirun_sweep_gives_each_run_its_folder(tmp_path, port):
    cmd = [sys.executable, "-m", "racer.train", "-m", f"hydra.sweep.dir={tmp_path / 'sweep'}", f"env.port={port}",
           *SMALL, "+exp=sac", "loss.compile=false", "total_steps=60", "checkpoint_every=0", "loss.lr=1e-4,3e-4"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    for n in ("0", "1"):
        assert (tmp_path / "sweep" / n / "checkpoint" / "state.pt").exists()


@pytest.mark.parametrize("preset", ["bc", "dagger", "da_rb", "dart", "smile"])
def test_distillation_presets_smoke(tmp_path, port, preset):
    run = tmp_path / preset
    out = train(run, port, f"+exp={preset}", "loss.demo_steps=600", "loss.epochs=2", "loss.iterations=1",
                "loss.steps_per_iter=300", "eval_max_ticks=300")  # fmt: skip
    stages = rows(run / "distill.csv")
    assert [r["stage"] for r in stages] == (["bc"] if preset == "bc" else ["bc", f"{preset} 1"])
    assert all(float(r["val_loss"]) > 0 for r in stages)
    assert int(stages[-1]["transitions"]) >= 600
    if preset == "dagger":
        assert int(stages[-1]["transitions"]) == 900  # DAgger aggregates every visited state
    if preset == "da_rb":
        assert int(stages[-1]["transitions"]) < 900  # DA-RB keeps only the critical ones
    if preset == "dart":  # the demonstrations were clean; the iteration's noise is the BC student's errors'
        assert int(stages[-1]["transitions"]) == 900
        assert float(stages[0]["noise_steer"]) == 0.0 and float(stages[1]["noise_steer"]) > 0.0
        obs, label = TensorDict.load_memmap(run / "dataset").select("observation", "action").values()
        # index 31 of the next state is the steer sent (past the launch assist's first 3 s of each collection)
        assert (obs[151:600, 31] - label[150:599, 0]).abs().max() < 1e-5  # the demonstrations: the expert's own
        assert (obs[751:900, 31] - label[750:899, 0]).abs().mean() > 1e-3  # the iteration: its steer plus noise
    if preset == "smile":  # two students mixed by Eq. 4 without the expert: the newest weighs more
        assert int(stages[-1]["transitions"]) == 900
        with pytest.raises(ValueError, match="mixture of students"):
            Student.load(run / "student.pt")
        policy = load_policy(run / "student.pt")
        assert len(policy.mixture.members) == 2
        assert policy.mixture.weights.tolist() == pytest.approx(smile_weights(2, 0.2, expert=False))
        summary = evaluate(tmp_path / "eval", port, "policy=checkpoint", f"checkpoint={run / 'student.pt'}")
        assert summary["ticks"] == 100
        return
    model = Student.load(run / "student.pt")
    assert sum(p.numel() for p in model.parameters()) == 108_674
    assert "validation loss" in out.stdout


def test_one_aids_configuration_from_teacher_to_student_to_evaluation(tmp_path, port):
    """The teacher's tuned shift point reaches the data collection, the student's checkpoint and its evaluation."""

    params = tmp_path / "teacher.json"
    params.write_text(json.dumps({"upshift_rpm": 17000.0}))
    run = tmp_path / "bc"
    train(run, port, "+exp=bc", f"teacher_params={params}", "loss.demo_steps=400", "loss.epochs=1",
          "eval_max_ticks=100")  # fmt: skip
    student = Student.load(run / "student.pt")
    assert student.aids["upshift_rpm"] == 17000.0
    summary = evaluate(tmp_path / "eval", port, "policy=checkpoint", f"checkpoint={run / 'student.pt'}")
    assert summary["aids"]["upshift_rpm"] == 17000.0


def test_dagger_from_the_planner_on_two_tracks_with_a_track_preview(tmp_path, port):
    """expert=planner over two tracks: each stage drives and laps both, the student reads the preview, and
    evaluation and residual training on top rebuild its observation (track models cached once)."""
    run, cache = tmp_path / "multi", tmp_path / "tracks"
    preview = "transforms.preview=[20,50,100]"
    train(run, port, "+exp=dagger", "expert=planner", "tracks=[corkscrew,street-1]", preview, f"track_cache={cache}",
          "transforms.lap_clock=false", "practice=2", "loss.expert_noise=0.2", "loss.expert_noise_ticks=10",
          "loss.mirror=true", "loss.demo_steps=600", "loss.epochs=2", "loss.iterations=1", "loss.steps_per_iter=300",
          "eval_max_ticks=300", timeout=400)  # fmt: skip
    assert sorted(p.name for p in cache.iterdir()) == [
        "road-corkscrew.car1-ow1.car.json", "road-corkscrew.car1-ow1.json", "road-street-1.car1-ow1.car.json",
        "road-street-1.car1-ow1.json",
    ]  # each track's model as the car's warm-up built it and, beside it, the car's
    stages = rows(run / "distill.csv")
    assert [r["stage"] for r in stages] == ["bc", "dagger 1"] and int(stages[-1]["transitions"]) == 900
    for r in stages:  # both tracks driven by each stage's lap, and the totals add them up
        each = [float(r[f"distance/{t}"]) for t in ("corkscrew", "street-1")]
        assert min(each) > 0 and float(r["distance"]) == pytest.approx(sum(each), abs=0.2)
    student = Student.load(run / "student.pt")
    assert student.observation == ObservationLayout(preview=(20.0, 50.0, 100.0), lap_clock=False)
    assert student.aids["tcs_sigma0"] == PlannerParams.named(None).tcs_sigma0  # the planner's aids
    data = TensorDict.load_memmap(run / "dataset")
    assert data["observation"].shape == (900, 35) and data["observation"][:, 32:].abs().max() > 0.1
    assert (data["observation"][:, 29:31] == 0).all()  # no lap clock: where and when on the lap read 0
    # DART: the demonstrations executed the expert's steer plus noise held 10 ticks (index 31 of the next state is
    # the steer sent), while the labels are the expert's own (past the launch assist's first 3 s)
    noise = data["observation"][151:300, 31] - data["action"][150:299, 0]
    assert noise.abs().mean() > 0.05 and ((noise[1:] - noise[:-1]).abs() < 1e-5).float().mean() >= 0.8
    summary = evaluate(tmp_path / "eval", port, "policy=checkpoint", f"checkpoint={run / 'student.pt'}",
                       "race.track=street-1", f"planner.cache={cache}")  # fmt: skip
    assert summary["ticks"] == 100 and summary["observation"] == {"stage": 1, "preview": [20.0, 50.0, 100.0], "lap_clock": False,
                                                                   "opponent_encoding": "linear", "opponent_motion": False,
                                                                   "commands": ""}
    residual = tmp_path / "residual"  # over both tracks: episodes take them in turn, evaluations lap each
    train(residual, port, "+exp=residual_sac", "loss.compile=false", f"base={run / 'student.pt'}", f"loss.demo={run / 'dataset'}",
          f"track_cache={cache}", "tracks=[corkscrew,street-1]", "total_steps=300", "collector.warmup_steps=100",
          "env.termination.max_ticks=100", "eval_every=150", "eval_max_ticks=50", "checkpoint_every=0")  # fmt: skip
    assert load_train_config(residual / "config.yaml").transforms.preview == []  # taken from the base, not given
    settings = resolve(load_train_config(residual / "config.yaml"))
    assert settings.transforms.observation == student.observation  # the base's observation
    assert [r["track"] for r in rows(residual / "episodes.csv")] == ["corkscrew", "street-1", "corkscrew"]
    evals = rows(residual / "evals.csv")
    assert [r["env_steps"] for r in evals] == ["0", "200", "300"]  # at episode ends
    assert {"lap_time/corkscrew", "lap_time/street-1"} <= set(evals[0])  # every track reported (50 ticks: no lap)
    trainer = OffPolicyTrainer(settings, residual)
    try:  # best_policy.pt is the best mean over the tracks, and a missing lap has no mean
        trainer.record_evaluation(attempts({"corkscrew": 70.0, "street-1": 80.0}))
        trainer.record_evaluation(attempts({"corkscrew": 60.0, "street-1": 95.0}))
        trainer.record_evaluation(attempts({"corkscrew": 50.0, "street-1": None}))
    finally:
        trainer.logger.close()
        for env in trainer.envs:
            env.close()
    assert torch.load(residual / "best_policy.pt", weights_only=True)["lap_time"] == 75.0
    last = rows(residual / "evals.csv")[-3:]
    assert [r["lap_time"] for r in last] == ["75.0", "77.5", ""] and last[2]["lap_time/corkscrew"] == "50.0"
    assert last[2]["end/street-1"] == "failed: OFF_TRACK" and last[2]["distance/street-1"] == "100.0"
    assert last[2]["end/corkscrew"] == "complete" and float(last[2]["distance"]) == 50.0  # (0 m and 100 m)


def test_the_traffic_distillation_preset_smoke(tmp_path, port):
    """+exp=dagger_traffic: the planner's labels among five robots reach a stage-2 student with the log-scaled
    opponent sectors and the preset's preview; distill.csv reports each stage's damage and its selection
    races (from the last slot), every stage's student is kept in stages/, and student.pt is the one those races
    rank first. With loss.pass_weight the student is branched and the dataset holds the planner's pass
    decisions."""
    run = tmp_path / "traffic"
    train(run, port, "+exp=dagger_traffic", "practice=1", f"track_cache={tmp_path / 'tracks'}", "loss.demo_steps=600",
          "loss.epochs=2", "loss.iterations=1", "loss.steps_per_iter=300", "eval_max_ticks=300",
          "select_races=2", "loss.lead_in=150", "loss.pass_weight=1", timeout=400)  # fmt: skip
    sides = TensorDict.load_memmap(run / "dataset")["expert_pass"]
    assert set(sides.tolist()) <= {-1, 0, 1} and 0 < (sides != 0).sum() < len(sides)  # it passed, and not always
    stages = rows(run / "distill.csv")
    assert [r["stage"] for r in stages] == ["bc", "dagger 1"] and all(r["damage"] != "" for r in stages)
    for r in stages:
        folder = run / "selection" / r["stage"].replace(" ", "_")
        cars = json.loads((folder / "races.json").read_text())["cars"]
        assert [c["start"] for c in cars] == [6, 6]  # two races from the last of six slots
        assert cars[0]["distance"] != cars[1]["distance"]  # the start noise makes them two races
        assert int(r["races_finished"]) == sum(c["finished"] for c in cars)
        assert float(r["race_damage"]) == round(sum(c["damage"] for c in cars) / 2, 1)
    kept = next(r["stage"] for r in stages if r["kept"] == "1").replace(" ", "_")
    assert kept == min(stages, key=selection_key)["stage"].replace(" ", "_")  # the first of the best ranked
    saved = Student.load(run / "student.pt").state_dict()
    stage = Student.load(run / "stages" / f"{kept}.pt").state_dict()
    assert all(torch.equal(saved[k], stage[k]) for k in saved)  # student.pt is the kept stage's student
    assert sorted(p.name for p in (run / "stages").iterdir()) == ["bc.pt", "dagger_1.pt"]
    student = Student.load(run / "student.pt")
    assert student.branched
    assert student.observation == ObservationLayout(2, (25, 50, 100, 150, 200), opponent_encoding="log")


def test_the_conditional_imitation_preset_smoke(tmp_path, port):
    """+exp=dagger_cil: the planner executes the commands it labels (its demonstrations hold every command, in
    the observation's last three values), a branched student learns them with its speed head, and racer.evaluate
    races it through the same commands and scores each."""
    run = tmp_path / "cil"
    train(run, port, "+exp=dagger_cil", "practice=0", f"track_cache={tmp_path / 'tracks'}", "loss.demo_steps=1500",
          "loss.epochs=2", "loss.iterations=1", "loss.steps_per_iter=300", "eval_max_ticks=300",
          "transforms.command_segment=[100,150]", timeout=400)  # fmt: skip
    obs = TensorDict.load_memmap(run / "dataset")["observation"]
    assert obs.shape == (1800, 32 + 7 + 3) and set(obs[:, -3:].argmax(-1).tolist()) == {0, 1, 2}  # the preview, then the command
    assert (obs[:, -3:].sum(-1) == 1).all()
    student = Student.load(run / "student.pt")
    assert student.conditional == "branched" and student.observation.commands
    summary = evaluate(tmp_path / "eval", port, "policy=checkpoint", f"checkpoint={run / 'student.pt'}",
                       "env.termination.max_ticks=600", "transforms.command_segment=[100,150]",
                       f"planner.cache={tmp_path / 'tracks'}")  # fmt: skip
    assert summary["observation"]["commands"] and set(summary["commands"]) == {"follow_line", "keep_left", "keep_right"}


def test_the_conditional_traffic_preset_smoke(tmp_path, port):
    """+exp=dagger_cil_traffic: the planner labels pass_left / pass_right / hold among five robots, a branched
    stage-2 student learns them, and a race of racer.evaluate scores each traffic command."""
    run = tmp_path / "cil_traffic"
    train(run, port, "+exp=dagger_cil_traffic", "practice=1", f"track_cache={tmp_path / 'tracks'}",
          "loss.demo_steps=900", "loss.epochs=2", "loss.iterations=1", "loss.steps_per_iter=300", "eval_max_ticks=300",
          "select_races=1", "transforms.command_segment=[50,80]", "transforms.command_settle=10", timeout=400)  # fmt: skip
    obs = TensorDict.load_memmap(run / "dataset")["observation"]
    assert obs.shape[-1] == 68 + 5 + 3 and len(set(obs[:, -3:].argmax(-1).tolist())) >= 2
    student = Student.load(run / "student.pt")
    assert student.conditional == "branched" and student.observation.commands == "traffic"
    out = tmp_path / "race"
    cmd = [sys.executable, "-m", "racer.evaluate", f"hydra.run.dir={out}", f"env.port={port}", "env.timeout_us=0",
           "+race=inferno5", "races=1", "env.termination.max_ticks=600", "policy=checkpoint",
           f"checkpoint={run / 'student.pt'}", "transforms.command_segment=[50,80]"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=200)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (commands,) = json.loads((out / "races.json").read_text())["commands"].values()  # the one policy's
    assert set(commands) == {"pass_left", "pass_right", "hold"} and all("passes" in c for c in commands.values())
    assert "): pass_left" in proc.stdout
