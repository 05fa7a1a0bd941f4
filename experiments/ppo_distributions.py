"""PPO's action heads on seed 003's steering task over several seeds: sample efficiency, success, lap time,
statistics and attributions.

    python experiments/ppo_distributions.py                       # 3 heads x 5 seeds, 100,000 steps each
    python experiments/ppo_distributions.py --heads beta normal --seeds 0 1 --steps 20000
    python experiments/ppo_distributions.py --camera --seeds 0 1 2 --steps 300000   # the task from frames
    python experiments/ppo_distributions.py --camera --seeds 0 1 2 --steps 300000 --stop-at-lap
    python experiments/ppo_distributions.py --camera --seeds 0 1 2 --steps 300000 --stop-at-lap --tables-only

Each run is ``python -m racer.train +exp=ppo_steer model.distribution=HEAD
seed=S total_steps=STEPS eval_every=EVAL``: the policy steers, the pedals hold
60 km/h, the first 3 s of each episode carry steering noise, leaving the
track ends the episode; two TORCS instances collect and a third drives the
deterministic evaluation laps (corkscrew, synchronous), so a completed
evaluation lap is a clean one. Then ``python -m racer.explain policy=run``
attributes each run's final steering to its inputs over one attempt at a lap
(integrated gradients) for the weighted beam deviance.

``--camera`` runs the task from frames instead (``+exp=ppo_steer_camera``: seed
003's CNN on the rendered 50 x 50 frames, each TORCS instance under its own
Xvfb): the runs are ``camera-HEAD-seedS``, the tables ``ppo_distributions_camera*``
(default ``--out`` ``outputs/experiments/ppo_distributions_camera``), and the
deviance is Grad-CAM's weighted spatial deviance over the frame's columns, in
pixels (``racer.explain``'s ``gradcam.csv``) instead of the beams', in degrees.

Writes into ``--out`` (default ``outputs/experiments/ppo_distributions``):

- ``ppo_distributions.csv|md``: per run, the steps to the first clean
  training lap and to the first clean evaluation lap, the share of clean
  evaluation laps, the last evaluation's lap time, the furthest an evaluation
  drove (m: the progress of runs without a lap), the mean return of the
  episodes of the run's last 10 % of steps, the median deviance;
- ``ppo_distributions_METRIC.csv|md``: per metric, :func:`racer.stats.compare`
  of the heads over the seeds (interquartile mean and its bootstrap interval,
  Hedges' g, Welch's and Mann-Whitney's p-values, Holm-corrected over the
  heads; the first head is the baseline). Steps to the first clean lap count
  the run's steps for a run without one (its budget, or with ``--stop-at-lap``
  the step it stopped at: censored, the test then compares a lower bound);
- ``ppo_curves.png``: the training episodes' mean return in bins of
  ``--bin`` steps, mean over the seeds with a 95 % bootstrap band;
- ``ppo_deviance.png``: the deviance's distribution per head (all frames of
  all seeds).

``--stop-at-lap`` ends each run at its first clean evaluation lap
(``loss.stop_at_lap=true``): the steps to the first clean evaluation lap
cost no more than they take, and the share of clean evaluation laps, the last
evaluation, the late return and the deviance are then those of the first policy that lapped.

Finished runs are kept and skipped on a rerun; a run the experiment was stopped in goes on from its last
checkpoint (every ``--eval-every`` steps). ``--tables-only`` runs nothing and writes the tables and plots
of the runs already trained and explained (their title counts them, the others are named and left out): a
partial table of a long experiment, which ``--publish`` can publish as it stands.

``--runs-from TABLE`` takes the rows of runs trained elsewhere from a per-run table this experiment wrote there
(its ``ppo_distributions*.csv``, or the ``.md`` that ``--publish`` copied to ``docs/results/``; run with the same
``--steps`` and ``--stop-at-lap``, which the rows do not record): the heads and seeds it holds are not run
again, and join the tables as they stand in it (the Markdown's floats to 5 significant digits). The plots show
only the runs in ``--out``, whose episodes and attributions they read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from common import (Job, absolute, arguments, finished, number, publish, read_csv, read_table, run_jobs,
                    save_plot, write_comparison, write_table)

HEADS = ("normal", "truncated_normal", "beta")


@dataclass(frozen=True)
class Task:
    """What differs between the task on the SCR vector and on frames (``--camera``)."""

    name: str  # the tables' and the default --out's name
    preset: str
    prefix: str  # of the run folders, so the two tasks never share a run
    deviance_file: str  # racer.explain's per-tick deviance
    deviance_metric: str  # the summary's column of its median, with its unit
    deviance_label: str


TASKS = {
    False: Task("ppo_distributions", "ppo_steer", "", "deviance.csv", "median_deviance_deg", "weighted beam deviance, deg"),
    True: Task("ppo_distributions_camera", "ppo_steer_camera", "camera-", "gradcam.csv", "median_deviance_px",
               "Grad-CAM's weighted spatial deviance, px"),
}  # fmt: skip
PORTS_PER_RUN = 3  # two collecting TORCS instances and the evaluation one
#: The per-run table's columns (:func:`summarise`'s keys) before the deviance's, which is the task's.
RUN_COLUMNS = ("head", "seed", "steps", "first_training_lap_steps", "first_eval_lap_steps", "clean_evals",
               "last_eval_lap_s", "furthest_eval_m", "late_mean_return")  # fmt: skip
TEXT_COLUMNS = ("head", "clean_evals")
INTEGER_COLUMNS = ("seed", "steps", "first_training_lap_steps", "first_eval_lap_steps")


def train_job(head: str, seed: int, args) -> Job:
    task = TASKS[args.camera]
    suffix = "-to-lap" if args.stop_at_lap else ""  # a run that stops at its first lap is not a whole one
    return Job(args.out, f"{task.prefix}{head}-seed{seed}{suffix}", "racer.train", (
        f"+exp={task.preset}", f"model.distribution={head}", f"seed={seed}", f"total_steps={args.steps}",
        f"eval_every={args.eval_every}", f"checkpoint_every={args.eval_every}",
        *(["loss.stop_at_lap=true"] if args.stop_at_lap else []),
    ))  # fmt: skip


def deviances(explained: Job, camera: bool) -> list[float]:
    """The finite per-tick deviances of one explained attempt: Grad-CAM's in px (``gradcam.csv``) for a camera
    run, the beams' in degrees (``deviance.csv``) otherwise."""
    rows = read_csv(explained.folder / TASKS[camera].deviance_file)
    return [float(r["deviance"]) for r in rows if r["deviance"] != "nan"]


def explain_job(train: Job, args) -> Job:
    return Job(train.out, f"{train.name}-explain", "racer.explain", (
        "policy=run", f"run={train.folder}", "component=0", f"max_ticks={args.explain_ticks}",
        f"planner.cache={train.out / 'tracks'}",
    ))  # fmt: skip


def summarise(head: str, seed: int, job: Job, explained: Job, camera: bool = False) -> dict:
    evals = read_csv(job.folder / "evals.csv")
    laps = read_csv(job.folder / "laps.csv")
    episodes = read_csv(job.folder / "episodes.csv")
    batches = read_csv(job.folder / "metrics.csv")
    steps = int(batches[-1]["env_steps"]) if batches else 0  # the run's length: its budget, or where it stopped
    clean = [int(r["env_steps"]) for r in evals if number(r["lap_time"]) is not None]
    reached = [number(r["distance"]) for r in evals if number(r.get("distance")) is not None]  # (m; older runs: none)
    late = [float(r["return"]) for r in episodes if int(r["env_steps"]) > 0.9 * steps]
    dev = deviances(explained, camera)
    return {
        "head": head, "seed": seed, "steps": steps,
        "first_training_lap_steps": int(laps[0]["env_steps"]) if laps else None,
        "first_eval_lap_steps": clean[0] if clean else None,
        "clean_evals": f"{len(clean)}/{len(evals)}",
        "last_eval_lap_s": number(evals[-1]["lap_time"]) if evals else None,
        "furthest_eval_m": max(reached) if reached else None,
        "late_mean_return": sum(late) / len(late) if late else None,
        TASKS[camera].deviance_metric: float(np.median(dev)) if dev else None,
    }  # fmt: skip


def carried_runs(path: Path, camera: bool) -> dict[tuple[str, int], dict]:
    """``{(head, seed): row}`` of a per-run table this experiment wrote (``--runs-from``), each row typed as
    :func:`summarise`'s (an empty cell: None).

    Raises:
        SystemExit: the table's columns are not this task's per-run table's.
    """
    rows = read_table(path)
    want = [*RUN_COLUMNS, TASKS[camera].deviance_metric]
    if list(rows[0]) != want:
        task = "--camera's" if camera else "the vector task's"
        raise SystemExit(f"error: --runs-from {path}: its columns {list(rows[0])} are not {task} per-run table's "
                         f"{want}; give the ppo_distributions{'_camera' if camera else ''} table of this task")

    def typed(column: str, cell: str):
        if column in TEXT_COLUMNS:
            return cell
        return None if cell == "" else int(cell) if column in INTEGER_COLUMNS else float(cell)

    return {(r["head"], int(r["seed"])): {c: typed(c, v) for c, v in r.items()} for r in rows}


def done_runs(runs: dict[str, list[tuple]], out: Path, required: bool = True) -> dict[str, list[tuple]]:
    """``{head: [(seed, train job, explain job)]}`` of the runs both trained and explained in ``out``; prints
    the others. A head with no such run is left out; none at all is an error when ``required``."""
    have = {j.name for j in finished([j for hr in runs.values() for _, t, e in hr for j in (t, e)])}
    missing = [t.name for hr in runs.values() for _, t, e in hr if not {t.name, e.name} <= have]
    if missing:
        print(f"left out, not yet trained and explained in {out}: {', '.join(missing)}")
    done = {h: [r for r in hr if r[1].name not in missing] for h, hr in runs.items()}
    if required and not any(done.values()):
        raise SystemExit(f"error: --tables-only: no run is trained and explained in {out} yet; run without it first")
    return {h: hr for h, hr in done.items() if hr}


def curves(jobs: dict[str, list[Job]], budget: int, bin_steps: int) -> dict:
    """``{head: (bin ends, (seeds, bins) mean episode return)}``; NaN in a bin where a seed ended no episode."""
    edges = np.arange(bin_steps, budget + bin_steps, bin_steps)
    out = {}
    for head, runs in jobs.items():
        grid = np.full((len(runs), len(edges)), np.nan)
        for i, job in enumerate(runs):
            ep = read_csv(job.folder / "episodes.csv")
            steps = np.array([int(r["env_steps"]) for r in ep])
            ret = np.array([float(r["return"]) for r in ep])
            for j, end in enumerate(edges):
                inside = (steps > end - bin_steps) & (steps <= end)
                if inside.any():
                    grid[i, j] = ret[inside].mean()
        out[head] = (edges, grid)
    return out


def plot_deviance(deviance: dict[str, list[float]], path: Path, camera: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    heads = [h for h, d in deviance.items() if d]
    ax.boxplot([deviance[h] for h in heads])
    ax.set_xticks(range(1, len(heads) + 1), heads)
    ax.set(ylabel=TASKS[camera].deviance_label, title="Steering attributions over a lap, all seeds")
    save_plot(fig, path)


def plot(runs: dict[str, list[tuple]], args, task: Task, carried: bool) -> None:
    """The learning curves (``ppo_curves.png``) and the deviance's distribution (``ppo_deviance.png``) of the
    runs in ``args.out``."""
    from racer import stats as st

    trained = {h: [j for _, j, _ in hr] for h, hr in runs.items()}
    fig_ax = st.plot_curves(curves(trained, args.steps, args.bin), ylabel="mean training episode return")
    fewest, most = min(map(len, runs.values())), max(map(len, runs.values()))
    seeds = f"{fewest}-{most}" if fewest < most else f"{most}"
    where = " (the runs of --out)" if carried else ""
    fig_ax.set_title(f"PPO heads on {task.preset}, {seeds} seeds{where}, 95 % bootstrap bands")
    save_plot(fig_ax.figure, args.out / "ppo_curves.png")
    deviance = {h: [d for _, _, e in hr for d in deviances(e, args.camera)] for h, hr in runs.items()}
    plot_deviance(deviance, args.out / "ppo_deviance.png", args.camera)


def main() -> None:
    parser = arguments(__doc__, "ppo_distributions", 3801)
    parser.add_argument("--heads", nargs="+", default=list(HEADS), help="model.distribution values")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=100_000, help="environment steps per run")
    parser.add_argument("--eval-every", type=int, default=10_240, help="steps between evaluation laps")
    parser.add_argument("--bin", type=int, default=8192, help="steps per point of the learning curves")
    parser.add_argument("--explain-ticks", type=int, default=6000, help="tick limit of the explained attempt")
    parser.add_argument("--camera", action="store_true", help="the task from rendered frames (+exp=ppo_steer_camera)")
    parser.add_argument("--stop-at-lap", action="store_true",
                        help="end each run at its first clean evaluation lap (loss.stop_at_lap): the steps to it "
                             "at the cost of the later evaluations")  # fmt: skip
    parser.add_argument("--tables-only", action="store_true",
                        help="run nothing: the tables and plots of the runs already trained and explained "
                             "(the others are named and left out)")  # fmt: skip
    parser.add_argument("--runs-from", type=Path, metavar="TABLE",
                        help="a per-run table this experiment wrote elsewhere (.csv or its published .md): the heads "
                             "and seeds it holds join the tables from it instead of being run")  # fmt: skip
    parser.set_defaults(parallel=1, out=None)
    args = parser.parse_args()
    task = TASKS[args.camera]
    out = args.out = args.out or absolute(Path("outputs/experiments") / task.name)  # the jobs'
    carried = carried_runs(args.runs_from, args.camera) if args.runs_from else {}
    carried = {k: r for k, r in carried.items() if k[0] in args.heads and k[1] in args.seeds}
    here = {h: [s for s in args.seeds if (h, s) not in carried] for h in args.heads}  # the runs of --out
    jobs = {h: [train_job(h, s, args) for s in here[h]] for h in args.heads}
    explained = {h: [explain_job(j, args) for j in js] for h, js in jobs.items()}
    runs = {h: list(zip(here[h], jobs[h], explained[h])) for h in args.heads}
    if args.tables_only:
        runs = done_runs(runs, out, required=not carried)
    else:
        run_jobs([j for js in jobs.values() for j in js], args.port, args.parallel, stride=PORTS_PER_RUN)
        run_jobs([j for js in explained.values() for j in js], args.port, args.parallel, stride=PORTS_PER_RUN)
    runs = {h: hr for h, hr in runs.items() if hr}
    rows = [summarise(h, s, j, e, args.camera) for h, hr in runs.items() for s, j, e in hr] + list(carried.values())
    rows.sort(key=lambda r: (args.heads.index(r["head"]), r["seed"]))
    heads = [h for h in args.heads if any(r["head"] == h for r in rows)]
    title = f"PPO heads on {task.preset}, {args.steps} steps per run"
    if len(rows) < len(args.heads) * len(args.seeds):
        title += f", the {len(rows)} of {len(args.heads) * len(args.seeds)} runs done"
    if carried:
        title += f" ({len(carried)} of them from --runs-from)"
    print(write_table(rows, out, task.name, title))
    for metric, censored in (("first_eval_lap_steps", True), ("first_training_lap_steps", True),
                             ("furthest_eval_m", False), ("late_mean_return", False), (task.deviance_metric, False)):  # fmt: skip
        # a run without a lap counts its own steps (a lower bound)
        values = {h: [r[metric] if r[metric] is not None else (r["steps"] if censored else None)
                      for r in rows if r["head"] == h] for h in heads}  # fmt: skip
        values = {h: [v for v in vs if v is not None] for h, vs in values.items()}  # no result and no censoring
        print(write_comparison(values, out, f"{task.name}_{metric}", metric, metric))
    if runs:
        plot(runs, args, task, carried=bool(carried))
    else:
        print(f"no plots: every run is from --runs-from, and the plots read the runs' own files in {out}")
    publish(out, args.publish)
    print(f"tables and plots in {out}")


if __name__ == "__main__":
    main()
