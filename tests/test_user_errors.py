"""A user's mistakes at the command line: each is one ``error:`` line and exit 2, before any TORCS starts."""

import subprocess
import sys

import pytest


def entry(module: str, *overrides: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *overrides], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("module", ["racer.train", "racer.evaluate", "racer.tune"])
def test_hydras_own_config_errors_exit_2(module):
    proc = entry(module, "+exp=nosuch" if module == "racer.train" else "race.laps=many")
    assert proc.returncode == 2, proc.stderr[-2000:]


def test_a_plus_key_the_schema_lacks_is_refused_with_the_close_name():
    proc = entry("racer.train", "+total_step=10", "+env.prot=3")
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "total_step (did you mean total_steps?)" in proc.stderr and "env.prot (did you mean env.port?)" in proc.stderr


def test_a_camera_run_without_xvfb_is_one_error_line_naming_the_packages(tmp_path):
    import os
    from pathlib import Path

    venv_bin = str(Path(sys.executable).parent)  # Xvfb and xdotool live in /usr/bin, not beside the interpreter
    proc = subprocess.run([sys.executable, "-m", "racer.train", f"hydra.run.dir={tmp_path}", "+exp=ppo_steer_camera"],
                          capture_output=True, text=True, timeout=120, env=dict(os.environ, PATH=venv_bin))  # fmt: skip
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("error: env.camera needs Xvfb (Debian package xvfb)")


def test_an_action_repeat_is_refused_where_laps_are_driven_tick_by_tick():
    proc = entry("racer.evaluate", "policy=simple", "env.action_repeat=4")
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "env.action_repeat=4: racer.evaluate drives tick by tick" in proc.stderr


def test_a_lead_in_is_refused_where_laps_are_scored_from_the_grid():
    proc = entry("racer.evaluate", "policy=simple", "env.lead_in=[0,100]")
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "env.lead_in=[0.0, 100.0]: racer.evaluate scores laps from the grid" in proc.stderr
