"""Copycat: BC with and without previous-steer noise, validation loss against distance driven in closed loop.

    python experiments/copycat.py                            # writes outputs/experiments/copycat/
    python experiments/copycat.py --seeds 0 1 2 3 --demo-steps 20000

Seed 004's student read its own previous steering command (observation index
31) and copied it: near-perfect validation loss, crashes in closed loop. The
fix is noise (sigma 0.15) on that input during training. This trains
``+exp=bc`` students of the shipped teacher (``conf/teacher/hillclimb.json``)
with ``transforms.steer_noise`` 0.15 and 0, several seeds each, and records
each student's validation loss (noise-free in both cases) and its
closed-loop standing-start attempt (lap time, or metres driven before it
failed; corkscrew, fuel and damage 1, synchronous).

Writes ``copycat.csv|md`` (per run, and the mean of each setting),
``copycat_stats.csv|md`` (distance driven over the seeds, sigma 0.15 against
0: interquartile mean with its bootstrap interval, Hedges' g, Welch's and
Mann-Whitney's p-values; :func:`racer.stats.compare`) and
``copycat.png`` (validation loss against distance driven). Finished runs are
kept and skipped on a rerun.
"""

from __future__ import annotations

from pathlib import Path

from common import Job, arguments, mean_std, number, publish, read_csv, run_jobs, save_plot, write_comparison, write_table

NOISE = (0.15, 0.0)


def job(out: Path, noise: float, seed: int, demo_steps: int, epochs: int) -> Job:
    return Job(out, f"noise{noise:g}-seed{seed}", "racer.train", (
        "+exp=bc", "teacher_params=conf/teacher/hillclimb.json", f"transforms.steer_noise={noise}", f"seed={seed}",
        f"loss.demo_steps={demo_steps}", f"loss.epochs={epochs}",
    ))  # fmt: skip


def row(noise: float, seed: int, j: Job) -> dict:
    stage = read_csv(j.folder / "distill.csv")[-1]
    return {"steer_noise": noise, "seed": seed, "val_loss": float(stage["val_loss"]),
            "distance_m": float(stage["distance"]), "lap_s": number(stage["lap_time"])}  # fmt: skip


def summary(noise: float, rows: list[dict]) -> dict:
    mine = [r for r in rows if r["steer_noise"] == noise]
    laps = [r["lap_s"] for r in mine if r["lap_s"] is not None]
    return {"steer_noise": noise, "seed": "mean", "val_loss": mean_std([r["val_loss"] for r in mine])[0],
            "distance_m": mean_std([r["distance_m"] for r in mine])[0],
            "lap_s": mean_std(laps)[0] if laps else None, "laps_completed": f"{len(laps)}/{len(mine)}"}  # fmt: skip


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for noise, marker in zip(NOISE, "os"):
        mine = [r for r in rows if r["steer_noise"] == noise]
        ax.scatter([r["distance_m"] for r in mine], [r["val_loss"] for r in mine], marker=marker, s=50,
                   label=f"previous-steer noise sigma {noise:g}")  # fmt: skip
    ax.set(xlabel="distance driven in closed loop, m (a full lap is about 3,600)", ylabel="validation loss (Eq. 7)",
           title="BC students of the teacher: copycat check")  # fmt: skip
    ax.legend()
    save_plot(fig, path)


def main() -> None:
    parser = arguments(__doc__, "copycat", 3501)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--demo-steps", type=int, default=20_000)
    parser.add_argument("--epochs", type=int, default=30)
    args = parser.parse_args()
    out = args.out
    runs = [(noise, seed, job(out, noise, seed, args.demo_steps, args.epochs))
            for seed in args.seeds for noise in NOISE]
    run_jobs([j for _, _, j in runs], args.port, args.parallel)
    rows = [row(noise, seed, j) for noise, seed, j in runs]
    table = [{**r, "laps_completed": ""} for r in rows] + [summary(noise, rows) for noise in NOISE]
    print(write_table(table, out, "copycat", f"Copycat check, {args.demo_steps} teacher transitions per student"))
    driven = {f"sigma {noise:g}": [r["distance_m"] for r in rows if r["steer_noise"] == noise] for noise in NOISE}
    print(write_comparison(driven, out, "copycat_stats", "Distance driven in closed loop, m", "distance_m"))
    plot(rows, out / "copycat.png")
    publish(out, args.publish)
    print(f"table and plot in {out}")


if __name__ == "__main__":
    main()
