"""Gear schedule: the teacher with an upshift at 8,200 rpm against 17,800 rpm (and its own tuned point).

    python experiments/gear_schedule.py                      # writes outputs/experiments/gear_schedule/
    python experiments/gear_schedule.py --teacher conf/teacher/hillclimb.json --laps 1

Seed 004 found its controllers short-shifting at about 8,200 rpm (the engine
revs to 18,700): a hard speed cap on every straight that lap times alone did
not show. This drives the same teacher through ``python -m racer.evaluate``
(standing start, corkscrew, fuel and damage 1, synchronous) with only the
gearbox changed: upshift 8,200 rpm, 17,800 rpm (racer's default) and the
teacher file's own tuned shift point. The downshift point keeps the default
ratio to the upshift (9,000 / 17,800) so the gearbox never hunts.

Writes ``gear_schedule.csv|md`` (lap time, top speed, highest gear used,
share of ticks at the rev limit band) and ``gear_schedule.png`` (speed and
gear against distance for each schedule). Finished runs are kept and skipped.
"""

from __future__ import annotations

import json
from pathlib import Path

from common import Job, arguments, publish, run_jobs, save_plot, write_table

from racer.teacher import TeacherParams
from racer.transforms import AidsConfig

DOWN_PER_UP = AidsConfig().downshift_rpm / AidsConfig().upshift_rpm


def job(out: Path, name: str, teacher: Path, laps: int, upshift: float | None) -> Job:
    overrides = ["policy=teacher", f"teacher.params={teacher}", f"race.laps={laps}", "env.timeout_us=0"]
    if upshift is not None:
        overrides += [f"transforms.aids.upshift_rpm={upshift}", f"transforms.aids.downshift_rpm={upshift * DOWN_PER_UP:.0f}"]
    return Job(out, name, "racer.evaluate", tuple(overrides))


def summarise(name: str, j: Job, upshift: float) -> dict:
    import pyarrow.parquet as pq

    summary = json.loads((j.folder / "summary.json").read_text())
    tel = pq.read_table(j.folder / "telemetry.parquet", columns=["gear", "speedX"]).to_pydict()
    laps = summary["laps"]
    return {
        "schedule": name, "upshift_rpm": round(upshift), "downshift_rpm": round(summary["aids"]["downshift_rpm"]),
        "outcome": summary["outcome"], "first_lap_s": laps[0]["time"] if laps else None,
        "best_lap_s": min(lap["time"] for lap in laps) if laps else None,
        "top_speed_kmh": max(tel["speedX"]), "highest_gear": int(max(tel["gear"])),
    }  # fmt: skip


def plot(runs: list[tuple[str, Job]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.parquet as pq

    fig, (ax_v, ax_g) = plt.subplots(2, 1, figsize=(12, 7), sharex=True, height_ratios=(3, 1))
    for name, j in runs:
        tel = pq.read_table(j.folder / "telemetry.parquet", columns=["distRaced", "speedX", "gear"]).to_pydict()
        ax_v.plot(tel["distRaced"], tel["speedX"], lw=1, label=name)
        ax_g.plot(tel["distRaced"], tel["gear"], lw=1, label=name)
    ax_v.set(ylabel="speed, km/h", title="teacher, standing start, corkscrew: gear schedules")
    ax_g.set(xlabel="distance raced, m", ylabel="gear")
    ax_v.legend()
    save_plot(fig, path)


def main() -> None:
    parser = arguments(__doc__, "gear_schedule", 3401)
    parser.add_argument("--teacher", type=Path, default=Path("conf/teacher/hillclimb.json"))
    parser.add_argument("--laps", type=int, default=1)
    args = parser.parse_args()
    out = args.out
    teacher = args.teacher.resolve()
    tuned = TeacherParams.load(teacher).aids().upshift_rpm
    schedules = [("upshift 8200", 8200.0), ("upshift 17800", 17800.0), (f"tuned {tuned:.0f}", None)]
    runs = [(name, job(out, name.replace(" ", "_"), teacher, args.laps, up)) for name, up in schedules]
    run_jobs([j for _, j in runs], args.port, args.parallel)
    rows = [summarise(name, j, up or tuned) for (name, up), (_, j) in zip(schedules, runs)]
    print(write_table(rows, out, "gear_schedule", f"Gear schedule, teacher {args.teacher}, {args.laps} lap(s)"))
    plot(runs, out / "gear_schedule.png")
    publish(out, args.publish)
    print(f"table and plot in {out}")


if __name__ == "__main__":
    main()
