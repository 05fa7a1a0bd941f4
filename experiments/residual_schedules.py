"""Residual SAC on a frozen BC base: the per-step schedule against the between-episodes schedule.

    python experiments/residual_schedules.py                 # writes outputs/experiments/residual_schedules/
    python experiments/residual_schedules.py --steps 20000 --seeds 0 1

First distils the shipped teacher (``conf/teacher/hillclimb.json``) into a
DAgger base (``+exp=dagger``, 2 iterations; its last closed-loop lap is the
base's figure: a BC-only base is fragile off its demonstrations and crashes
under exploration noise), then trains
``+exp=residual_sac`` on it with ``collector=per_step`` (one gradient step
after every environment step, inside the control loop) and
``collector=between_episodes`` (the same number of gradient steps, run while
the car is parked after each episode; seed 004, section 4.3), same seeds,
same step budget. The anchor's beta decays to 0 over the run (``--steps``).
Before learning, and at the first episode end after every ``--steps / 10`` steps, a deterministic standing-start
lap is driven (synchronous, fuel and damage 1).

Writes ``residual_schedules.csv|md`` (per run: base lap, lap before learning,
best and last evaluation lap, clean evaluation laps, episodes, wall minutes),
``residual_schedules_stats.csv|md`` (the last evaluation lap over the seeds:
interquartile mean with its bootstrap interval, and with two or more seeds
Hedges' g, Welch's and Mann-Whitney's p-values; :func:`racer.stats.compare`) and ``residual_schedules.png`` (evaluation lap time and episode return against
environment steps). Finished runs are kept and skipped on a rerun.
"""

from __future__ import annotations

import json
from pathlib import Path

from common import Job, arguments, number, publish, read_csv, run_jobs, save_plot, write_comparison, write_table

SCHEDULES = ("per_step", "between_episodes")


def base_job(out: Path, demo_steps: int) -> Job:
    return Job(out, "base", "racer.train", (
        "+exp=dagger", "teacher_params=conf/teacher/hillclimb.json", f"loss.demo_steps={demo_steps}", "loss.epochs=30",
        "loss.iterations=2", "loss.steps_per_iter=5000",
    ))  # fmt: skip


def residual_job(out: Path, base: Path, schedule: str, seed: int, steps: int) -> Job:
    return Job(out, f"{schedule}-seed{seed}", "racer.train", (
        "+exp=residual_sac", f"base={base}", f"collector={schedule}", f"seed={seed}", f"total_steps={steps}",
        f"loss.beta_steps={steps}", f"eval_every={steps // 10}", f"checkpoint_every={steps // 4}",
        f"replay.size={steps}", f"collector.warmup_steps={min(5000, steps // 10)}",
    ))  # fmt: skip


def summarise(job: Job, schedule: str, seed: int, base_lap: float | None) -> dict:
    evals = [number(r["lap_time"]) for r in read_csv(job.folder / "evals.csv")]
    clean = [t for t in evals if t is not None]
    episodes = read_csv(job.folder / "episodes.csv")
    minutes = json.loads((job.folder / "done.json").read_text())["minutes"]
    return {
        "schedule": schedule, "seed": seed, "base_lap_s": base_lap, "before_learning_s": evals[0],
        "best_eval_s": min(clean) if clean else None, "last_eval_s": evals[-1],
        "clean_evals": f"{len(clean)}/{len(evals)}", "episodes": len(episodes), "wall_min": minutes,
        "better_than_base": bool(clean and base_lap and min(clean) < base_lap),
    }  # fmt: skip


def plot(runs: list[tuple[str, Job]], base_lap: float | None, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_lap, ax_ret) = plt.subplots(1, 2, figsize=(12, 4.5))
    for label, job in runs:
        ev = [(int(r["env_steps"]), number(r["lap_time"])) for r in read_csv(job.folder / "evals.csv")]
        ax_lap.plot([s for s, t in ev if t], [t for s, t in ev if t], marker="o", label=label)
        ep = read_csv(job.folder / "episodes.csv")
        ax_ret.plot([int(r["env_steps"]) for r in ep], [float(r["return"]) for r in ep], marker=".", label=label)
    if base_lap:
        ax_lap.axhline(base_lap, color="k", ls="--", label=f"DAgger base {base_lap:.2f} s")
    ax_lap.set(xlabel="environment steps", ylabel="deterministic standing-start lap, s", title="evaluation laps")
    ax_ret.set(xlabel="environment steps", ylabel="episode return", title="training episodes")
    ax_lap.legend()
    ax_ret.legend()
    save_plot(fig, path)


def main() -> None:
    parser = arguments(__doc__, "residual_schedules", 3301)
    parser.add_argument("--steps", type=int, default=40_000, help="environment steps per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--demo-steps", type=int, default=20_000, help="teacher transitions of the base")
    args = parser.parse_args()
    out = args.out
    base = base_job(out, args.demo_steps)
    run_jobs([base], args.port)
    base_lap = number(read_csv(base.folder / "distill.csv")[-1]["lap_time"])
    student = base.folder / "student.pt"
    jobs = [(sch, seed, residual_job(out, student, sch, seed, args.steps)) for seed in args.seeds for sch in SCHEDULES]
    run_jobs([j for _, _, j in jobs], args.port, args.parallel)
    rows = [summarise(j, sch, seed, base_lap) for sch, seed, j in jobs]
    print(write_table(rows, out, "residual_schedules", f"Residual SAC schedules, {args.steps} steps per run"))
    last = {sch: [r["last_eval_s"] for r in rows if r["schedule"] == sch and r["last_eval_s"] is not None]
            for sch in SCHEDULES}  # fmt: skip
    print(write_comparison(last, out, "residual_schedules_stats", "Last evaluation lap, s, over the seeds", "lap_s"))
    plot([(f"{sch} seed {seed}", j) for sch, seed, j in jobs], base_lap, out / "residual_schedules.png")
    publish(out, args.publish)
    print(f"table and plot in {out}")


if __name__ == "__main__":
    main()
