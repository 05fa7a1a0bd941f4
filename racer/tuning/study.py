"""The Optuna study over a controller's parameter space (the teacher's or the planner's), run by N worker processes.

Each worker owns one TORCS instance on its own port and runs trials while the
parent hands it tickets, one per trial: a run delivers exactly ``n_trials``
finished trials. Storage: a SQLite file in WAL mode by default (several
processes write to it), or any Optuna RDB URL (``postgresql://...``) to share
one study across machines. Studies resume: a second run on the same storage
continues the same study and its search (each worker's sampler is seeded from
the seed and the study's size at the start of the run, so a resumed study draws
new points, a fresh one with the same seed the same ones). A worker that dies
mid-trial (killed, out of memory) has its trial failed at once by the parent and
run again once with the same parameters, by a new worker on the same port, in
the same run; a trial whose whole run was killed is failed by its missing
heartbeat when a later run starts, and run again once.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import socket
import sqlite3
import threading
import time
import warnings
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path

import optuna

from racer.envs.torcs.instance import PortBusy, check_port, port_is_free
from racer.tuning.objective import TrialConditions, searches, trial_score

# heartbeats and their retry callback are marked experimental; they are what makes a killed run's trial rerun
warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)

#: How often a trial whose worker died (or went silent) is run again.
RETRIES = 1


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
    silent for ``grace`` s (its run was killed) is marked failed when a worker next starts a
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
        heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=RETRIES),
    )  # fmt: skip


def suggest(trial: optuna.Trial, space: dict[str, tuple[float, float, float]]) -> dict[str, float]:
    """One point of ``space`` (name -> (default, low, high)) as ``name -> value``."""
    return {name: trial.suggest_float(name, low, high) for name, (_, low, high) in space.items()}


def worker_seed(seed: int, trials: int, launch: int) -> int:
    """The TPE seed of a run's ``launch``-th worker (0, 1, ... in start order, replacements
    included) on a study that held ``trials`` trials when the run started. TPE's first trials are
    random draws from this seed: a resumed study, or a replacement worker, draws new points; a fresh
    study with the same ``seed`` the same ones."""
    digest = hashlib.sha256(f"{seed}/{trials}/{launch}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def worker_name(pid: int) -> str:
    """The ``worker`` user attribute of the trials that process ``pid`` of this machine runs."""
    return f"{socket.gethostname()}:{pid}"


SAMPLERS = ("tpe", "cmaes")


@dataclass(frozen=True)
class Sampling:
    """How the workers draw points: ``tpe`` (Optuna's TPE) or ``cmaes`` (CMA-ES from the study's start point,
    a local search; ``sigma0`` is its first step as a fraction of each parameter's range)."""

    kind: str = "tpe"
    sigma0: float = 0.1

    def __post_init__(self) -> None:
        if self.kind not in SAMPLERS:
            raise ValueError(f"sampler={self.kind!r}: choose one of {SAMPLERS}")
        if not 0 < self.sigma0 <= 1:
            raise ValueError(f"sigma0={self.sigma0}: give the first step as a fraction of each range, in (0, 1]")

    def sampler(self, seed: int, x0: dict[str, float]) -> optuna.samplers.BaseSampler:
        if self.kind == "cmaes":
            with warnings.catch_warnings():  # Optuna 4.9 deprecates x0 and sigma0 (for OptunaHub) with no in-core successor
                warnings.filterwarnings("ignore", message=r".*`(x0|sigma0)`.*", category=FutureWarning)
                return optuna.samplers.CmaEsSampler(x0=x0, sigma0=self.sigma0, seed=seed)
        return optuna.samplers.TPESampler(seed=seed)


def worker(
    url: str, name: str, port: int, cond: TrialConditions, seed: int, beat: tuple[int, int], conn: Connection,
    controller: str, sampling: Sampling, x0: dict[str, float], claim,
) -> None:  # fmt: skip
    """Run trials of ``controller`` on ``port``, one per ticket: ask the parent on ``conn`` before each trial;
    ``x0`` is the study's start point (where CMA-ES starts); ``claim`` the run's lock for taking a trial
    (:func:`run_trial`)."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    search = searches()[controller]
    sampler = sampling.sampler(seed, x0)
    store = storage(url, *beat)
    study = optuna.load_study(study_name=name, storage=store, sampler=sampler)
    me = worker_name(os.getpid())

    def objective(trial: optuna.Trial) -> float:
        trial.set_user_attr("worker", me)  # how the parent finds this trial if this process dies
        results = search.trial(search.from_flat(suggest(trial, search.space)), port, cond)
        if len(results) == 1:
            result = results[0]
            trial.set_user_attr("laps", result.laps)
            trial.set_user_attr("failure", None if result.complete else result.outcome)
            trial.set_user_attr("distance", result.distance)
            trial.set_user_attr("damage", result.damage)
        else:
            races = cond.races()
            trial.set_user_attr("laps", {race.track: r.laps for race, r in zip(races, results)})
            failed = {race.track: r.outcome for race, r in zip(races, results) if not r.complete}
            trial.set_user_attr("failure", failed or None)
            trial.set_user_attr("distance", {race.track: r.distance for race, r in zip(races, results)})
            trial.set_user_attr("damage", {race.track: r.damage for race, r in zip(races, results)})
        return trial_score(results, cond.score, cond.damage_penalty)

    try:
        while True:
            conn.send("ready")
            if not conn.recv():
                break
            run_trial(study, store, objective, claim, beat[0])
    except (EOFError, OSError):  # the parent is gone: stop after the trial in hand
        pass
    finally:
        conn.close()


def run_trial(
    study: optuna.Study, store: optuna.storages.RDBStorage, objective, claim, interval: float
) -> optuna.trial.FrozenTrial | None:
    """One trial, as ``study.optimize(n_trials=1)`` runs it, but with ``claim`` (a lock the run's workers share)
    held while the trial is taken: Optuna hands an enqueued trial to whichever worker asks, and on SQLite (no
    row locks) two workers asking at once may both take it. A trial that raises is failed with a warning; a
    trial failed meanwhile by the parent (it took this worker for dead) is left as it is. ``store`` is the
    study's storage, where the trial's heartbeat goes every ``interval`` s. Returns the trial as stored, or
    None when it could not be told."""
    with claim:
        optuna.storages.fail_stale_trials(study)  # a killed run's trials: failed, and queued again once
        trial = study.ask()
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(interval):
            store.record_heartbeat(trial._trial_id)

    heart = threading.Thread(target=beat, daemon=True)
    store.record_heartbeat(trial._trial_id)
    heart.start()
    try:
        value, state = objective(trial), None
    except Exception as e:  # noqa: BLE001 - a trial's failure is the study's data, not the worker's end
        value, state = None, optuna.trial.TrialState.FAIL
        print(f"trial {trial.number} failed: {type(e).__name__}: {e}", flush=True)
    finally:
        stop.set()
        heart.join()
    try:
        return study.tell(trial, value, state=state)
    except optuna.exceptions.UpdateFinishedTrialError as e:
        print(f"trial {trial.number} was finished elsewhere meanwhile ({e}); going on", flush=True)
        return None


@dataclass
class _Worker:
    """The parent's handle on one worker: its slot (port ``port + slot``), process and pipe, and
    whether it holds a ticket (is running a trial)."""

    slot: int
    port: int
    proc: mp.process.BaseProcess
    conn: Connection
    holding: bool = False


def fail_trials_of(
    study: optuna.Study, store: optuna.storages.RDBStorage, who: str, why: str
) -> tuple[list[int], bool]:
    """Fail the running trials of dead worker ``who`` (its ``worker`` attribute), with ``failure``
    = ``why``, and queue each again once (as a missing heartbeat would). Returns the failed trials'
    numbers and whether the worker's ticket goes back (its trial runs again, or it had none yet)."""
    study_id = store.get_study_id_from_name(study.study_name)
    retry = store.get_heartbeat_stale_trial_callback()
    failed, again = [], True
    for t in store.get_all_trials(study_id, deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        if t.user_attrs.get("worker") != who:
            continue
        trial_id = store.get_trial_id_from_study_id_trial_number(study_id, t.number)
        try:
            store.set_trial_user_attr(trial_id, "failure", why)
            if not store.set_trial_state_values(trial_id, state=optuna.trial.TrialState.FAIL):
                continue
        except optuna.exceptions.UpdateFinishedTrialError:  # failed meanwhile by a heartbeat elsewhere
            continue
        failed.append(t.number)
        again = len(optuna.storages.RetryHeartbeatStaleTrialCallback.retry_history(t)) < RETRIES
        retry(study, store.get_trial(trial_id))  # queues it with system attrs failed_trial, retry_history
    return failed, again


def wait_port_free(port: int, timeout: float = 30.0) -> bool:
    """Wait until UDP ``port`` is free (a dead worker's TORCS gets SIGTERM when the worker dies)."""
    deadline = time.monotonic() + timeout
    while not port_is_free(port) and time.monotonic() < deadline:
        time.sleep(0.1)
    return port_is_free(port)


def check_ports(port: int, workers: int) -> None:
    """Raise (ValueError, PortBusy) before any trial when a worker's port (``port + slot``) is out of range or held."""
    for slot in range(workers):
        check_port(port + slot)
        if not port_is_free(port + slot):
            free = next((p for p in range(port + workers, 65536 - workers)
                         if all(port_is_free(p + k) for k in range(workers))), None)  # fmt: skip
            raise PortBusy(
                f"UDP port {port + slot} (worker {slot + 1} of {workers}: ports port .. port + {workers - 1}) is already "
                f"in use by another process; stop it or give racer.tune another port=P"
                + (f" (P={free} is free for {workers} worker(s) now)" if free else "")
            )


def best_trial(study: optuna.Study) -> optuna.trial.FrozenTrial:
    """The study's best finished trial whose laps all completed (a failed lap scores, so that the search
    learns from it, but it is never a result).

    Raises:
        ValueError: no trial completed its laps.
    """
    done = [t for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
            if not t.user_attrs.get("failure")]  # fmt: skip
    if not done:
        raise ValueError(
            f"no trial of study {study.study_name!r} completed its laps, so there is no best point to export; "
            "look at the trials' 'failure' attribute (optuna-dashboard) and the workers' messages above"
        )
    return min(done, key=lambda t: t.value)


def run_study(
    url: str, name: str, n_trials: int, workers: int, port: int, cond: TrialConditions, seed: int = 0,
    beat: tuple[int, int] = (10, 60), start=None, echo=print, controller: str = "teacher",
    sampling: Sampling = Sampling(),
) -> optuna.Study:  # fmt: skip
    """Create or resume the study, run ``n_trials`` more trials on ``workers`` processes, and return the study.

    ``controller`` names the search (:func:`racer.tuning.objective.searches`: ``teacher`` or ``planner``);
    ``beat`` is (heartbeat interval, grace period) in s, see :func:`storage`;
    ``start`` is the first trial of a new study, the controller's parameters (default: its defaults), and
    where ``sampling`` CMA-ES starts.
    The parent hands out one ticket per trial; a worker that dies holding one
    has its trial failed and queued again (once), its ticket back in the pool,
    and is replaced on its port. Raises RuntimeError when the workers exited
    (crashed at start) before the trials were delivered.
    """
    check_ports(port, workers)
    url = prepare_storage(url)
    store = storage(url, *beat)
    study = optuna.create_study(study_name=name, storage=store, direction="minimize", load_if_exists=True)
    size = len(study.get_trials(deepcopy=False))  # the run's place in the study: its workers' seeds
    search = searches()[controller]
    x0 = search.to_flat(start if start is not None else search.default())
    if not size:  # start the search from the given point (default: the controller's defaults)
        study.enqueue_trial(x0)
    optuna.storages.fail_stale_trials(study)  # a killed run's trial: failed now, its retry queued for this run
    ctx = mp.get_context("spawn")
    claim = ctx.Lock()
    launches = 0

    def launch(slot: int) -> _Worker:
        nonlocal launches
        conn, child = ctx.Pipe()
        args = (url, name, port + slot, cond, worker_seed(seed, size, launches), beat, child, controller, sampling, x0,
                claim)  # fmt: skip
        proc = ctx.Process(target=worker, args=args, daemon=False)
        proc.start()
        child.close()
        launches += 1
        return _Worker(slot, port + slot, proc, conn)

    t0 = time.monotonic()
    left = n_trials  # tickets
    live = [launch(i) for i in range(workers)]
    codes = []
    try:
        while live:
            ready = set(wait([w.conn for w in live] + [w.proc.sentinel for w in live]))
            for w in list(live):
                if w.conn in ready:
                    try:
                        w.conn.recv()  # ready for a trial; its previous one (if any) is over
                        w.holding = left > 0
                        left -= w.holding
                        w.conn.send(w.holding)
                        continue
                    except (EOFError, OSError):  # it died
                        pass
                elif w.proc.sentinel not in ready:
                    continue
                w.proc.join()
                w.conn.close()
                live.remove(w)
                code = w.proc.exitcode
                if code == 0:
                    continue
                codes.append(code)
                if not w.holding:  # died before or between trials: not replaced
                    echo(f"worker {w.proc.pid} on port {w.port} exited with code {code}")
                    continue
                failed, again = fail_trials_of(study, store, worker_name(w.proc.pid), f"worker exited with code {code}")
                left += again
                echo(f"worker {w.proc.pid} on port {w.port} died (exit code {code}) in trial(s) {failed}: "
                     f"failed{', queued again' if again and failed else ''}")  # fmt: skip
                if left > 0:
                    if not wait_port_free(w.port):
                        echo(f"port {w.port} is still held 30 s after its worker died; starting a new worker anyway")
                    live.append(launch(w.slot))
    finally:
        for w in live:  # interrupted: our own worker processes, by their own handles; their trials fail now
            if w.proc.is_alive():
                w.proc.terminate()
            w.proc.join()
            try:
                fail_trials_of(study, store, worker_name(w.proc.pid), "run interrupted")
            except Exception as e:  # noqa: BLE001 - the heartbeat fails them later
                echo(f"could not fail the trial of worker {w.proc.pid}: {e}")
    hours = (time.monotonic() - t0) / 3600
    done = n_trials - left
    echo(f"{done} trials in {hours * 60:.1f} min with {workers} worker(s): {done / hours:.0f} trials/hour")
    if left:
        raise RuntimeError(f"the workers exited (codes {codes}) with {left} of {n_trials} trials to run")
    return study
