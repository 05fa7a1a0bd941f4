"""Seeds 001 and 002 on a race track: a branched, an early and a late conditional student of the planner, over
training seeds, each raced through the same commanded episodes.

    python experiments/cil_injection.py                             # 5 seeds, 25 episodes each (corkscrew)
    python experiments/cil_injection.py --seeds 0 1 --episodes 3 --iterations 1 --demo-steps 10000

Training: ``python -m racer.train +exp=dagger_cil model=cil_NAME seed=S`` (the planner executes and labels the
high-level commands; one budget for all). Evaluation: ``--episodes`` time trials of each student,
``python -m racer.evaluate policy=checkpoint checkpoint=RUN/student.pt seed=E``: episode E's command schedule is
seeded by E, so every student drives the same commands in the same places (paired episodes). An episode's
success is the mean over its scored segments of the share inside the band (0 for a segment in which the car
left the track: :mod:`racer.transforms.command`); its lap time counts when it lapped.

Writes ``cil_injection.csv|md`` (per network: episodes, laps, success per command, lap time), the tests of
seed 001 (``cil_injection_wilcoxon.csv|md``: Wilcoxon signed-rank on the paired episodes' success, each pair of
networks, Holm-corrected) and of seed 002 (``cil_injection_tests.csv|md``: Welch's t-test, Cohen's d and the
Kolmogorov-Smirnov test on the episodes' success and on the lap times, each pair), and ``cil_injection.png``.
Finished runs are kept and skipped on a rerun.
"""

from __future__ import annotations

import json
from itertools import combinations
from pathlib import Path

from common import Job, arguments, mean_std, publish, run_jobs, save_plot, write_table

from racer import stats
from racer.transforms.command import COMMANDS

NETWORKS = ("branched", "early", "late")


def train_job(network: str, seed: int, args) -> Job:
    return Job(args.out, f"{network}-seed{seed}", "racer.train", (
        "+exp=dagger_cil", f"model=cil_{network}", f"seed={seed}", f"race.track={args.track}",
        f"practice={args.practice}", f"loss.demo_steps={args.demo_steps}", f"loss.iterations={args.iterations}",
        f"loss.steps_per_iter={args.steps_per_iter}", f"loss.epochs={args.epochs}",
    ))  # fmt: skip


def eval_job(train: Job, episode: int, args) -> Job:
    return Job(train.out, f"{train.name}-episode{episode}", "racer.evaluate", (
        "policy=checkpoint", f"checkpoint={train.folder / 'student.pt'}", f"seed={episode}", "env.timeout_us=0",
        f"race.track={args.track}", "telemetry.plots=false",
    ))  # fmt: skip


def episode(summary: dict) -> dict:
    """One evaluation's success (the mean of its commands' successes, weighted by their segments), each
    command's, and its lap time (None without a lap)."""
    scored = {k: v for k, v in summary["commands"].items() if v["success"] is not None}
    segments = sum(v["segments"] for v in scored.values())
    overall = sum(v["success"] * v["segments"] for v in scored.values()) / segments if segments else 0.0
    lap = summary["laps"][0]["time"] if summary["laps"] else None
    return {"success": overall, "lap": lap, **{c: summary["commands"][c]["success"] for c in COMMANDS}}


def tests(results: dict[str, list[float]], paired: bool) -> list[dict]:
    """Every pair of networks: Wilcoxon signed-rank (``paired``: the same episodes) with Holm, else Welch,
    Cohen's d and KS."""
    rows = []
    for a, b in combinations([n for n in NETWORKS if len(results[n]) > 1], 2):
        x, y = results[a], results[b]
        if paired:
            rows.append({"pair": f"{a} - {b}", "n": len(x), "wilcoxon_p": stats.wilcoxon(x, y).p_value})
        else:
            rows.append({"pair": f"{a} - {b}", "n": f"{len(x)}, {len(y)}", "welch_p": stats.welch(x, y).p_value,
                         "cohens_d": stats.cohens_d(x, y), "ks_p": stats.ks(x, y).p_value})  # fmt: skip
    if paired and rows:
        for row, p in zip(rows, stats.holm([r["wilcoxon_p"] for r in rows])):
            row["wilcoxon_p_holm"] = float(p)
    return rows


def plot(per: dict[str, list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for k, network in enumerate(NETWORKS):
        for j, command in enumerate(COMMANDS):
            values = [e[command] for e in per[network] if e[command] is not None]
            ax.scatter([j + 0.2 * (k - 1)] * len(values), values, color=f"C{k}", alpha=0.5,
                       label=network if j == 0 else None)  # fmt: skip
    ax.set_xticks(range(len(COMMANDS)), COMMANDS)
    ax.set(ylabel="share of the segment inside the band", title="success per command, one dot per episode")
    ax.legend()
    save_plot(fig, path)


def main() -> None:
    parser = arguments(__doc__, "cil_injection", 3671)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=int, default=25, help="evaluation episodes of each student (seed 002: 25)")
    parser.add_argument("--track", default="corkscrew")
    parser.add_argument("--demo-steps", type=int, default=30_000)
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--steps-per-iter", type=int, default=10_000)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--practice", type=int, default=4, help="the planner's practice laps before it teaches")
    args = parser.parse_args()
    out = args.out
    trains = {n: [train_job(n, s, args) for s in args.seeds] for n in NETWORKS}
    evals = {n: [eval_job(t, e, args) for t in js for e in range(args.episodes)] for n, js in trains.items()}
    run_jobs([j for js in trains.values() for j in js], args.port, args.parallel)
    run_jobs([j for js in evals.values() for j in js], args.port, args.parallel)
    per = {n: [episode(json.loads((j.folder / "summary.json").read_text())) for j in js] for n, js in evals.items()}
    rows = []
    for network, eps in per.items():
        laps = [e["lap"] for e in eps if e["lap"] is not None]
        row = {"network": network, "episodes": len(eps), "laps": len(laps),
               "success": mean_std([e["success"] for e in eps])[0]}  # fmt: skip
        for c in COMMANDS:
            row[f"success {c}"] = mean_std([e[c] for e in eps if e[c] is not None])[0]
        row["lap_mean_s"], row["lap_std_s"] = mean_std(laps)
        rows.append(row)
    print(write_table(rows, out, "cil_injection", f"Command injection over seeds {args.seeds}, {args.episodes} episodes each"))
    success = {n: [e["success"] for e in eps] for n, eps in per.items()}
    paired = tests(success, paired=True)
    if paired:
        print(write_table(paired, out, "cil_injection_wilcoxon", "Success, paired episodes: Wilcoxon signed-rank, Holm"))
    unpaired = [{"metric": "success", **r} for r in tests(success, paired=False)]
    laps = {n: [e["lap"] for e in eps if e["lap"] is not None] for n, eps in per.items()}
    unpaired += [{"metric": "lap_s", **r} for r in tests(laps, paired=False)]
    if unpaired:
        print(write_table(unpaired, out, "cil_injection_tests", "Success and lap time: Welch, Cohen's d, KS"))
    plot(per, out / "cil_injection.png")
    publish(out, args.publish)
    print(f"tables and plot in {out}")


if __name__ == "__main__":
    main()
