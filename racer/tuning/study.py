"""The Optuna study over the teacher's parameter space, run by N worker processes.

Each worker owns one TORCS instance on its own port and pulls trials from the
shared storage until the study holds ``n_trials`` finished trials. Storage:
a SQLite file in WAL mode by default (several processes write to it), or any
Optuna RDB URL (``postgresql://...``) to share one study across machines.
Studies resume: a second run on the same storage continues the same study,
and a trial whose worker was killed is failed by its missing heartbeat and
run again once.
"""

from __future__ import annotations

import multiprocessing as mp
import sqlite3
import time
import warnings
from pathlib import Path

import optuna

from racer.teacher import SPACE, TeacherParams
from racer.tuning.objective import TrialConditions, run_trial, score

# heartbeats and their retry callback are marked experimental; they are what makes a killed worker's trial rerun
warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)


def prepare_storage(url: str) -> str:
    """Create a SQLite file's folder and switch it to WAL mode; other URLs pass through."""
    if url.startswith("sqlite:///"):
        path = Path(url[len("sqlite:///") :])
        path.parent.mkdir(parents=True, exist_ok=True)
        with sqlite3.connect(path) as con:
            con.execute("PRAGMA journal_mode=WAL")
    return url


def storage(url: str, heartbeat: int = 10, grace: int = 60) -> optuna.storages.RDBStorage:
    """Optuna's RDB storage with heartbeats: a running trial reports every ``heartbeat`` s; one
    silent for ``grace`` s (its worker was killed) is marked failed when a worker next starts a
    trial, and run again once with the same parameters. A server database gets no connection
    pool (a worker holds no idle connection between trials, so many machines' workers stay under
    the server's connection limit)."""
    if url.startswith("sqlite"):
        kwargs = {"connect_args": {"timeout": 60}}
    else:
        from sqlalchemy.pool import NullPool

        kwargs = {"poolclass": NullPool}
    return optuna.storages.RDBStorage(
        url, engine_kwargs=kwargs, heartbeat_interval=heartbeat, grace_period=grace,
        heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=1),
    )  # fmt: skip


def suggest(trial: optuna.Trial) -> TeacherParams:
    return TeacherParams.from_flat({name: trial.suggest_float(name, low, high) for name, (_, low, high) in SPACE.items()})


def _finished(study: optuna.Study) -> int:
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
    return len(study.get_trials(deepcopy=False, states=states))


def worker(url: str, name: str, port: int, cond: TrialConditions, n_trials: int, seed: int, beat: tuple[int, int]) -> None:
    """Run trials on ``port`` until the study has ``n_trials`` finished ones."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed)
    study = optuna.load_study(study_name=name, storage=storage(url, *beat), sampler=sampler)

    def objective(trial: optuna.Trial) -> float:
        result = run_trial(suggest(trial), port, cond)
        trial.set_user_attr("laps", result.laps)
        trial.set_user_attr("failure", None if result.complete else result.outcome)
        trial.set_user_attr("distance", result.distance)
        return score(result, cond.score)

    while _finished(study) < n_trials:
        study.optimize(objective, n_trials=1, catch=(Exception,))


def run_study(
    url: str, name: str, n_trials: int, workers: int, port: int, cond: TrialConditions, seed: int = 0,
    beat: tuple[int, int] = (10, 60), start: TeacherParams | None = None, echo=print,
) -> optuna.Study:  # fmt: skip
    """Create or resume the study, run ``workers`` processes, and return the study.

    ``beat`` is (heartbeat interval, grace period) in s, see :func:`storage`;
    ``start`` is the first trial of a new study (default: the hand-set teacher).
    """
    url = prepare_storage(url)
    study = optuna.create_study(study_name=name, storage=storage(url, *beat), direction="minimize", load_if_exists=True)
    if not study.trials:  # start the search from the given point (default: the hand-set teacher)
        study.enqueue_trial((start or TeacherParams()).to_flat())
    optuna.storages.fail_stale_trials(study)  # a killed worker's trial: failed now, its retry queued for this run
    before = _finished(study)
    target = before + n_trials
    t0 = time.monotonic()
    ctx = mp.get_context("spawn")
    procs = [
        ctx.Process(target=worker, args=(url, name, port + i, cond, target, seed + i, beat), daemon=False)
        for i in range(workers)
    ]
    for p in procs:
        p.start()
    try:
        for p in procs:
            p.join()
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()  # our own worker processes, by their own handles
                p.join()
    hours = (time.monotonic() - t0) / 3600
    done = _finished(study) - before
    echo(f"{done} trials in {hours * 60:.1f} min with {workers} worker(s): {done / hours:.0f} trials/hour")
    return study
