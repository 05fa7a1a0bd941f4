"""racer's SAC beside Stable-Baselines3's SAC on the same real-TORCS task: same env, budget and seeds.

    python experiments/sb3_baseline.py                      # writes outputs/experiments/sb3_baseline/
    python experiments/sb3_baseline.py --steps 40000 --seeds 0 1 2 3 4

For each seed, ``python -m racer.train +exp=sac`` (TorchRL's SACLoss, LayerNorm trunks, the compiled
gradient step) and ``experiments/sb3_sac.py`` (SB3's SAC with racer's settings where SB3 has them, on
``racer/TorcsDrive-v0``: the same race, transform stack, reward and end predicates) train for ``--steps``
environment steps with one gradient step per step after ``--steps / 10`` uniform random ones, and drive a
deterministic standing-start lap before learning, at the first episode end after every ``--steps / 10``
steps and of the final weights. Both run torch on one thread beside their TORCS, one run at a time
(``--parallel 1``), so wall times compare.

Writes ``sb3_baseline.csv|md`` (per run: best and last evaluation lap, clean evaluation laps, episodes,
mean return of the last 10 episodes, updates, wall minutes, env steps and updates per second),
``sb3_baseline_stats.csv|md`` (that mean return over the seeds: :func:`racer.stats.compare`, SB3 the
baseline) and ``sb3_baseline.png`` (episode return, and evaluation laps or, where none lapped, episode
length, against environment steps and against wall time). Finished runs are kept and skipped on a rerun;
the summary line is ``racer / SB3 = X`` (env steps per second).
"""

from __future__ import annotations

import json
from pathlib import Path

from common import Job, arguments, number, publish, read_csv, run_jobs, save_plot, write_comparison, write_table

SIDES = ("SB3", "racer")
LAST = 10  # episodes whose mean return is a run's figure


def job(out: Path, side: str, seed: int, steps: int) -> Job:
    common = (f"seed={seed}", f"total_steps={steps}", f"eval_every={steps // 10}")
    if side == "racer":
        return Job(out, f"racer-seed{seed}", "racer.train", (
            "+exp=sac", *common, f"collector.warmup_steps={steps // 10}", f"replay.size={steps}",
            f"checkpoint_every={steps // 4}",
        ))  # fmt: skip
    return Job(out, f"sb3-seed{seed}", "sb3_sac.py", (*common, f"warmup_steps={steps // 10}"))


def updates(j: Job, side: str) -> int:
    if side == "SB3":
        return json.loads((j.folder / "summary.json").read_text())["updates"]
    import torch

    return torch.load(j.folder / "checkpoint" / "state.pt", weights_only=True)["counters"]["updates"]


def summarise(j: Job, side: str, seed: int, steps: int) -> dict:
    evals = [number(r["lap_time"]) for r in read_csv(j.folder / "evals.csv")]
    clean = [t for t in evals if t is not None]
    episodes = read_csv(j.folder / "episodes.csv")
    last = [float(r["return"]) for r in episodes[-LAST:]]
    minutes = json.loads((j.folder / "done.json").read_text())["minutes"]
    n = updates(j, side)
    return {
        "side": side, "seed": seed, "best_eval_s": min(clean) if clean else None,
        "last_eval_s": evals[-1] if evals else None, "clean_evals": f"{len(clean)}/{len(evals)}",
        "episodes": len(episodes), "last_return": sum(last) / len(last) if last else None, "updates": n,
        "wall_min": minutes, "steps_per_s": steps / (60 * minutes), "updates_per_s": n / (60 * minutes),
    }  # fmt: skip


def plot(runs: list[tuple[str, Job]], path: Path) -> None:
    """Episode return (top) and evaluation laps (bottom; episode length where no evaluation lapped) against
    environment steps (left) and wall time (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lapped = any(number(r["lap_time"]) for _, j in runs for r in read_csv(j.folder / "evals.csv"))
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    colours = {"SB3": "tab:blue", "racer": "tab:red"}
    for label, j in runs:
        side = label.split()[0]
        ep = read_csv(j.folder / "episodes.csv")
        ev = [r for r in read_csv(j.folder / "evals.csv") if number(r["lap_time"])]
        below, key = (ev, "lap_time") if lapped else (ep, "length")
        for col, x in enumerate(("env_steps", "wall_s")):
            scale = 1.0 if x == "env_steps" else 1 / 60
            axes[0, col].plot([float(r[x]) * scale for r in ep], [float(r["return"]) for r in ep], ".-", ms=3,
                              color=colours[side], alpha=0.7, label=label)  # fmt: skip
            axes[1, col].plot([float(r[x]) * scale for r in below], [float(r[key]) for r in below], ".-", ms=3,
                              color=colours[side], alpha=0.7, label=label)  # fmt: skip
    for col, xlabel in enumerate(("environment steps", "wall time, min")):
        axes[0, col].set(xlabel=xlabel, ylabel="episode return", title="training episodes")
        if lapped:
            axes[1, col].set(xlabel=xlabel, ylabel="evaluation lap, s", title="deterministic standing-start laps")
        else:
            axes[1, col].set(xlabel=xlabel, ylabel="episode length, ticks",
                             title="training episodes (no evaluation lapped)")  # fmt: skip
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    save_plot(fig, path)


def main() -> None:
    parser = arguments(__doc__, "sb3_baseline", 3401)
    parser.add_argument("--steps", type=int, default=20_000, help="environment steps per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.set_defaults(parallel=1)
    args = parser.parse_args()
    out = args.out
    runs = [(side, seed, job(out, side, seed, args.steps)) for seed in args.seeds for side in SIDES]
    run_jobs([j for _, _, j in runs], args.port, args.parallel, stride=2)  # SB3 evaluates on port + 1
    rows = [summarise(j, side, seed, args.steps) for side, seed, j in runs]
    print(write_table(rows, out, "sb3_baseline", f"racer SAC and SB3 SAC, {args.steps} steps per run"))
    returns = {side: [r["last_return"] for r in rows if r["side"] == side and r["last_return"] is not None]
               for side in SIDES}  # fmt: skip
    print(write_comparison(returns, out, "sb3_baseline_stats", f"Mean return of the last {LAST} episodes", "return"))
    plot([(f"{side} seed {seed}", j) for side, seed, j in runs], out / "sb3_baseline.png")
    speed = {side: sum(r["steps_per_s"] for r in rows if r["side"] == side) / len(args.seeds) for side in SIDES}
    ratio = speed["racer"] / speed["SB3"]
    print(f"racer / SB3 = {ratio:.2f} (env steps per second, mean over {len(args.seeds)} seeds)")
    publish(out, args.publish)
    print(f"table and plot in {out}")


if __name__ == "__main__":
    main()
