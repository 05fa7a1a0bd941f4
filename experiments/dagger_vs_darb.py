"""DAgger against DA-RB over several training seeds: lap completion and lap time, with intervals and tests.

    python experiments/dagger_vs_darb.py                     # 5 seeds each; writes outputs/experiments/dagger_vs_darb/
    python experiments/dagger_vs_darb.py --seeds 0 1 --iterations 2 --steps-per-iter 3000

Both distil the shipped teacher (``conf/teacher/hillclimb.json``) from the
same teacher demonstrations: ``+exp=dagger`` aggregates every state the
learner visits, ``+exp=da_rb`` only DA-RB's critical states (brake
criterion). After each iteration the student drives one closed-loop
standing-start lap (corkscrew, fuel and damage 1, synchronous).

Writes ``dagger_vs_darb.csv|md`` (per method and iteration: laps completed
out of the seeds, lap time mean and standard deviation, aggregate size) and
``dagger_vs_darb_stats.csv|md`` (the last stage's lap times over the seeds that
lapped: interquartile mean with its bootstrap interval, Hedges' g, Welch's and
Mann-Whitney's p-values, Holm-corrected; :func:`racer.stats.compare`) and
``dagger_vs_darb.png`` (lap time of every seed after every iteration; a
failed lap is drawn at the bottom with the metres it drove). Finished runs
are kept and skipped on a rerun.
"""

from __future__ import annotations

from pathlib import Path

from common import Job, arguments, mean_std, number, publish, read_csv, run_jobs, save_plot, write_comparison, write_table

METHODS = ("dagger", "da_rb")


def job(method: str, seed: int, args) -> Job:
    return Job(args.out, f"{method}-seed{seed}", "racer.train", (
        f"+exp={method}", "teacher_params=conf/teacher/hillclimb.json", f"seed={seed}",
        f"loss.demo_steps={args.demo_steps}", f"loss.iterations={args.iterations}",
        f"loss.steps_per_iter={args.steps_per_iter}", f"loss.epochs={args.epochs}",
    ))  # fmt: skip


def table(stages: dict[str, list[list[dict]]]) -> list[dict]:
    """One row per method and stage (bc, iteration 1, ...) over the seeds."""
    rows = []
    for method, runs in stages.items():
        for i in range(len(runs[0])):
            at = [run[i] for run in runs]
            laps = [number(s["lap_time"]) for s in at if number(s["lap_time"]) is not None]
            mean, std = mean_std(laps)
            rows.append({
                "method": method, "stage": at[0]["stage"], "laps_completed": f"{len(laps)}/{len(at)}",
                "lap_mean_s": mean, "lap_std_s": std, "lap_best_s": min(laps) if laps else None,
                "transitions_mean": mean_std([float(s["transitions"]) for s in at])[0],
            })  # fmt: skip
    return rows


def plot(stages: dict[str, list[list[dict]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    laps = [number(s["lap_time"]) for runs in stages.values() for run in runs for s in run]
    floor = min((v for v in laps if v is not None), default=80.0) - 0.6  # where a failed attempt is drawn
    for k, (method, runs) in enumerate(stages.items()):
        for seed, run in enumerate(runs):
            x = [i + 0.08 * (k - 0.5) for i in range(len(run))]
            y = [number(s["lap_time"]) for s in run]
            ax.plot(x, [v if v is not None else float("nan") for v in y], marker="o", color=f"C{k}", alpha=0.6,
                    label=method if seed == 0 else None)  # fmt: skip
            fails = [(xi, s) for xi, yi, s in zip(x, y, run) if yi is None]
            ax.scatter([xi for xi, _ in fails], [floor] * len(fails), marker="x", color=f"C{k}")
            for xi, s in fails:
                ax.annotate(f"{float(s['distance']):.0f} m", (xi, floor), xytext=(3, -10 - 8 * seed),
                            textcoords="offset points", color=f"C{k}", fontsize=6)  # fmt: skip
    ax.set_xticks(range(len(runs[0])), [s["stage"].split()[-1] if " " in s["stage"] else "bc" for s in runs[0]])
    ax.set(xlabel="stage (bc, then iteration)", ylabel="closed-loop standing-start lap, s",
           title="DAgger against DA-RB, one line per seed (x at the bottom: no lap, metres driven)")  # fmt: skip
    ax.legend()
    save_plot(fig, path)


def main() -> None:
    parser = arguments(__doc__, "dagger_vs_darb", 3601)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--demo-steps", type=int, default=20_000)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--steps-per-iter", type=int, default=5_000)
    parser.add_argument("--epochs", type=int, default=30)
    args = parser.parse_args()
    out = args.out
    jobs = {m: [job(m, seed, args) for seed in args.seeds] for m in METHODS}
    run_jobs([j for js in jobs.values() for j in js], args.port, args.parallel)
    stages = {m: [read_csv(j.folder / "distill.csv") for j in js] for m, js in jobs.items()}
    md = write_table(table(stages), out, "dagger_vs_darb", f"DAgger against DA-RB over seeds {args.seeds}")
    print(md)
    final = {m: [number(run[-1]["lap_time"]) for run in runs if number(run[-1]["lap_time"]) is not None]
             for m, runs in stages.items()}  # fmt: skip
    print(write_comparison(final, out, "dagger_vs_darb_stats", "Last stage's lap time, s, over the seeds that lapped", "lap_s"))
    plot(stages, out / "dagger_vs_darb.png")
    publish(out, args.publish)
    print(f"table and plot in {out}")


if __name__ == "__main__":
    main()
