"""python -m racer.evaluate on real TORCS: files, repeatability, a failed lap, one aids configuration."""

import json
import subprocess
import sys

import pytest

from racer.envs import RaceConfig
from racer.envs.torcs.instance import TorcsCrashed
from racer.evaluation.telemetry import SENSOR_COLUMNS, read_rows
from racer.transforms import AidsConfig, DrivingAids, TransformsConfig, build_transforms

pytestmark = pytest.mark.torcs


def evaluate(tmp_path, name, *overrides):
    out = tmp_path / name
    cmd = [sys.executable, "-m", "racer.evaluate", f"hydra.run.dir={out}", *overrides]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads((out / "summary.json").read_text()), out, proc.stdout


def test_teacher_lap_files_and_repeatability(tmp_path, port):
    args = (f"env.port={port}", "env.timeout_us=0", "telemetry.format=csv")
    first, out, stdout = evaluate(tmp_path, "a", *args)
    again, _, _ = evaluate(tmp_path, "b", *args)
    assert first["outcome"] == "complete" and len(first["laps"]) == 1
    lap = first["laps"][0]
    assert lap["time"] == again["laps"][0]["time"]  # same policy, same lap time
    assert lap["time"] < 100 and lap["damage"] == 0 and lap["off_track_time"] == 0
    assert f"{lap['time']:.3f} s" in stdout
    for name in ("telemetry.csv", "speed.png", "line.png", "corners.txt"):
        assert (out / name).stat().st_size > 0, name
    rows = read_rows(out / "telemetry.csv")
    assert set(SENSOR_COLUMNS) <= set(rows[0]) and {"action_steer", "cmd_gear", "r_progress"} <= set(rows[0])
    for row in rows:  # the recorded terms are the env's own reward, term by term
        terms = sum(v for k, v in row.items() if k.startswith("r_"))
        assert terms == pytest.approx(row["reward"], abs=1e-3)
    assert len(first["corners"]) >= 5  # corkscrew has a dozen


def test_failed_lap_keeps_its_telemetry_and_reason(tmp_path, port):
    reckless = tmp_path / "reckless.json"
    reckless.write_text(json.dumps({"apex_coeff": 40.0, "reach_coeff": 800.0, "brake_gain": 0.01}))
    summary, out, _ = evaluate(tmp_path, "c", f"env.port={port}", "env.timeout_us=0", f"teacher.params={reckless}",
                               "telemetry.plots=false")  # fmt: skip
    assert summary["outcome"].startswith("failed") and summary["laps"] == []
    assert summary["end_reason"] in ("OFF_TRACK", "REVERSED", "STUCK", "DAMAGE")
    assert len(read_rows(out / "telemetry.parquet")) == summary["ticks"] > 100


def test_one_aids_configuration_serves_every_path(tmp_path, port):
    aids = AidsConfig(upshift_rpm=8200, downshift_rpm=4500)
    stack = build_transforms(TransformsConfig(aids=aids))
    assert next(t for t in stack if isinstance(t, DrivingAids)).config is aids
    summary, out, _ = evaluate(tmp_path, "d", f"env.port={port}", "env.timeout_us=0", "transforms.aids.upshift_rpm=8200",
                               "transforms.aids.downshift_rpm=4500",
                               "env.termination.max_ticks=1500", "telemetry.plots=false")  # fmt: skip
    assert summary["aids"]["upshift_rpm"] == 8200
    rows = read_rows(out / "telemetry.parquet")
    # with the short-shift schedule the engine stays under 9,000 rpm (SCR field 9,425) below top gear
    assert max(r["rpm"] for r in rows if 2 <= r["gear"] < 6) < 9425
    assert max(r["gear"] for r in rows) >= 3


def test_race_telemetry_from_the_command_line_labels_the_cars_states_with_the_expert(tmp_path, port):
    """``races=1 telemetry.expert=teacher``: the analytic teacher's action beside the scripted driver's, every
    tick of a 150-tick race with one robot."""
    out = tmp_path / "race"
    cmd = [sys.executable, "-m", "racer.evaluate", f"hydra.run.dir={out}", "policy=simple", "races=1",
           f"env.port={port}", "env.timeout_us=0", "env.termination.max_ticks=150", "telemetry.format=csv",
           "telemetry.expert=teacher", "race.opponents=[{module: inferno, index: 1}]"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = read_rows(out / "telemetry" / "race_01.csv")
    assert len(rows) == 150 and {"expert_steer", "expert_accel_brake", "action_steer"} <= set(rows[0])
    assert any(r["expert_steer"] != r["action_steer"] for r in rows)  # two drivers' actions, not one copied
    assert all(-1 <= r["expert_steer"] <= 1 for r in rows)


def test_evaluate_attaches_to_a_robot_started_apart_and_laps_as_on_its_own_torcs(tmp_path, port):
    """env.attach: racer.evaluate drives the race of a server it did not start (racer's robot started here, with
    no client pinned, as a league's server runs) and laps the teacher as on the TORCS it starts itself."""
    from racer.envs.torcs.instance import TorcsInstance

    args = ("policy=teacher", "race.laps=1", "env.timeout_us=0", "telemetry.plots=false")
    own, _, _ = evaluate(tmp_path, "own", f"env.port={port}", *args)
    with TorcsInstance(RaceConfig(laps=1), port=port + 1, timeout_us=0) as server:
        attached, out, _ = evaluate(tmp_path, "attached", f"env.port={port + 2}", f"env.attach=127.0.0.1:{port + 1}",
                                    "env.track_length=3608.4463", *args)  # fmt: skip
        assert server.running and server.starts == 1  # racer started no other TORCS for it
    assert attached["laps"] and attached["laps"][0]["time"] == own["laps"][0]["time"]
    assert attached["track_length"] == 3608.4463


def test_an_attached_server_that_does_not_restart_its_race_is_named(port):
    from racer.envs import TorcsEnv, TorcsEnvConfig
    from racer.envs.torcs.instance import TorcsInstance

    with TorcsInstance(RaceConfig(laps=1, races=1), port=port, timeout_us=0):
        env = TorcsEnv(TorcsEnvConfig(attach=f"127.0.0.1:{port}", track_length=3608.4463))
        try:
            env.reset()
            with pytest.raises(TorcsCrashed, match=f"the SCR server at 127.0.0.1:{port} \\(env.attach\\) did not answer"):
                env.reset()  # racer's robot ends its only race at (meta 1): nothing to come back to
        finally:
            env.close()


@pytest.mark.parametrize("bad", ["localhost", "127.0.0.1", "127.0.0.1:x", "1.2.3:3001", "127.0.0.1:80"])
def test_a_malformed_attach_address_is_named(bad):
    from racer.envs import TorcsEnvConfig

    with pytest.raises(ValueError, match="env.attach=|port 80 is out of range"):
        TorcsEnvConfig(attach=bad).validate()
