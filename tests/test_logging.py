"""The training logs' CSV files: a wall clock on every row that a resumed run goes on from, old files kept whole."""

import csv

from racer.training.logging import MetricsLogger


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_rows_carry_the_runs_wall_clock_and_a_resume_goes_on_from_the_last_kept_row(tmp_path):
    log = MetricsLogger(tmp_path)
    log.lap({"env_steps": 10}, 80.0)
    log._wall = 100.0  # as if the run had been going for 100 s
    log.lap({"env_steps": 20}, 79.0)
    log.lap({"env_steps": 30}, 78.0)
    log.close()
    walls = [float(r["wall_s"]) for r in read(tmp_path / "laps.csv")]
    assert walls[0] < 1.0 and 100.0 <= walls[1] <= walls[2]
    resumed = MetricsLogger(tmp_path)
    resumed.truncate(20)  # the checkpoint was at step 20: the row at 30 goes, the clock resumes at row 20's
    resumed.lap({"env_steps": 30}, 77.0)
    resumed.close()
    rows = read(tmp_path / "laps.csv")
    assert [r["env_steps"] for r in rows] == ["10", "20", "30"] and rows[2]["lap_time"] == "77.0"
    assert float(rows[2]["wall_s"]) >= walls[1]


def test_a_file_without_the_wall_clock_keeps_its_columns(tmp_path):
    (tmp_path / "laps.csv").write_text("env_steps,lap_time\n10,80.0\n")
    log = MetricsLogger(tmp_path)
    log.lap({"env_steps": 20}, 79.0)
    log.close()
    assert (tmp_path / "laps.csv").read_text() == "env_steps,lap_time\n10,80.0\n20,79.0\n"
