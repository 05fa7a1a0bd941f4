"""Seed 000's family of imitation methods over training seeds and tracks: BC, DAgger, DA-RB, SMILe, DART and BC on
triangular perturbations, each distilling the planner.

    python experiments/imitation_family.py                                  # 5 seeds, 3 tracks
    python experiments/imitation_family.py --seeds 0 1 --tracks corkscrew --iterations 2 --steps-per-iter 3000

Every run is ``python -m racer.train +exp=METHOD expert=planner race.track=TRACK seed=S`` with one budget and
the main job's base's observation (``transforms.preview``, ``--preview``) and budget: the same teacher
demonstrations (``--demo-steps``, 40,000), then ``--iterations`` of ``--steps-per-iter`` steps (2 of 10,000;
on corkscrew no student of 20,000 demonstrations and 2 of 5,000 lapped, with or without the preview)
(``triangular`` is ``+exp=bc loss.triangular=A``: its demonstrations alone, with seed 000's perturbations).
Each run's last stage drives one closed-loop standing-start lap (its ``distill.csv``).

Writes ``imitation_family.csv|md`` (per method and track: laps completed out of the seeds, the lap rate's
Wilson interval, lap time mean and standard deviation, mean distance before failure, labels used), per track
``imitation_family_TRACK_stats.csv|md`` (lap times over the seeds that lapped, :func:`racer.stats.compare`
against BC) and ``imitation_family.png``. Finished runs are kept and skipped on a rerun.
"""

from __future__ import annotations

from pathlib import Path

from common import Job, arguments, mean_std, number, publish, read_csv, run_jobs, save_plot, write_comparison, write_table

from racer.stats import proportion_ci
from racer.training.config import BASE_PREVIEW

METHODS = ("bc", "dagger", "da_rb", "smile", "dart", "triangular")


def job(method: str, track: str, seed: int, args) -> Job:
    preset = "bc" if method == "triangular" else method
    extra = (f"loss.triangular={args.triangular}",) if method == "triangular" else (
        f"loss.iterations={args.iterations}", f"loss.steps_per_iter={args.steps_per_iter}")  # fmt: skip
    preview = ",".join(f"{d:g}" for d in args.preview)
    return Job(args.out, f"{method}-{track}-seed{seed}", "racer.train", (
        f"+exp={preset}", "expert=planner", f"race.track={track}", f"seed={seed}", f"practice={args.practice}",
        f"loss.demo_steps={args.demo_steps}", f"loss.epochs={args.epochs}", f"transforms.preview=[{preview}]", *extra,
    ))  # fmt: skip


def table(last: dict[tuple[str, str], list[dict]]) -> list[dict]:
    """One row per method and track over the seeds, from each run's last stage."""
    rows = []
    for (method, track), runs in last.items():
        laps = [number(r["lap_time"]) for r in runs if number(r["lap_time"]) is not None]
        failed = [float(r["distance"]) for r in runs if number(r["lap_time"]) is None]
        low, high = proportion_ci(len(laps), len(runs))
        mean, std = mean_std(laps)
        rows.append({
            "method": method, "track": track, "laps_completed": f"{len(laps)}/{len(runs)}",
            "lap_rate_ci": f"{low:.2f}-{high:.2f}", "lap_mean_s": mean, "lap_std_s": std,
            "distance_before_failure_m": mean_std(failed)[0] if failed else None,
            "labels": mean_std([float(r["transitions"]) for r in runs])[0],
        })  # fmt: skip
    return rows


def plot(last: dict[tuple[str, str], list[dict]], tracks: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tracks), figsize=(4.5 * len(tracks), 4), squeeze=False)
    for ax, track in zip(axes[0], tracks):
        for k, method in enumerate(METHODS):
            runs = last.get((method, track), [])
            laps = [number(r["lap_time"]) for r in runs]
            ax.scatter([k] * len(laps), [v if v is not None else float("nan") for v in laps], color=f"C{k}")
            misses = sum(v is None for v in laps)
            if misses:
                ax.annotate(f"{misses} no lap", (k, 0.02), xycoords=("data", "axes fraction"), ha="center",
                            fontsize=7, color=f"C{k}")  # fmt: skip
        ax.set_xticks(range(len(METHODS)), METHODS, rotation=30)
        ax.set(title=track, ylabel="last stage's standing-start lap, s")
    save_plot(fig, path)


def main() -> None:
    parser = arguments(__doc__, "imitation_family", 3651)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--tracks", type=lambda s: s.split(","), default=["corkscrew", "alpine-1", "e-track-2"])
    parser.add_argument("--demo-steps", type=int, default=40_000)  # the main job's base's budget (base_build)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--steps-per-iter", type=int, default=10_000)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--practice", type=int, default=4, help="the planner's practice laps before it teaches")
    parser.add_argument("--triangular", type=float, default=0.3, help="peak steer of the triangular perturbations")
    parser.add_argument("--preview", type=float, nargs="*", default=list(BASE_PREVIEW),
                        help="m ahead of the track preview every student reads (the main job's base's; none: Table 1 alone)")
    args = parser.parse_args()
    out = args.out
    jobs = {(m, t): [job(m, t, seed, args) for seed in args.seeds] for m in METHODS for t in args.tracks}
    run_jobs([j for js in jobs.values() for j in js], args.port, args.parallel)
    last = {key: [read_csv(j.folder / "distill.csv")[-1] for j in js] for key, js in jobs.items()}
    print(write_table(table(last), out, "imitation_family", f"Seed 000's imitation methods over seeds {args.seeds}"))
    for track in args.tracks:
        laps = {m: [number(r["lap_time"]) for r in last[(m, track)] if number(r["lap_time"]) is not None]
                for m in METHODS}  # fmt: skip
        print(write_comparison(laps, out, f"imitation_family_{track}_stats",
                               f"{track}: last stage's lap time, s, over the seeds that lapped", "lap_s"))  # fmt: skip
    plot(last, args.tracks, out / "imitation_family.png")
    publish(out, args.publish)
    print(f"tables and plot in {out}")


if __name__ == "__main__":
    main()
