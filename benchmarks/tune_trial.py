"""Teacher trials per hour: racer.tune's trial beside the same trial driven through TorchRL's TorcsEnv, in one run.

    python benchmarks/tune_trial.py [--trials 6] [--workers 2] [--laps 3] [--rounds 2]

Both variants race the shipped teacher (``conf/teacher/hillclimb.json``) for a
``--laps``-lap trial under scoring conditions, synchronous: ``lane`` is
``racer.tuning.objective.run_trial`` (a TorcsLane driven directly, aids by
``apply_aids``); ``env`` is the same trial through the TorchRL path
(``TransformedEnv(TorcsEnv, DrivingAids)``, one ``env.step`` per tick). Each
round runs ``--trials`` trials of one variant on ``--workers`` processes (each
with its own TORCS instance), then the other, alternating which goes first, so
both share the machine's noise. The clock of a round starts once its workers
have imported racer (a racer.tune run's workers do that once, not once a
trial). Reported: lap times of each (they must agree) and trials per hour.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time

from racer.envs import RaceConfig, TorcsEnv
from racer.laps import LapResult, drive, env_steps
from racer.teacher import Teacher, TeacherParams
from racer.transforms import DrivingAids
from racer.tuning.objective import TrialConditions, run_trial

PARAMS = "conf/teacher/hillclimb.json"


def env_trial(params: TeacherParams, port: int, cond: TrialConditions) -> LapResult:
    """The reference: the same trial through TorchRL (TransformedEnv, env.step per tick)."""
    from torchrl.envs import TransformedEnv

    env = TransformedEnv(TorcsEnv(cond.env_config(port)), DrivingAids(params.aids()))
    try:
        return drive(env_steps(env, Teacher(params)), laps=cond.scored_laps)
    finally:
        env.close()


def worker(variant: str, port: int, n: int, laps: int, out, go) -> None:
    trial = run_trial if variant == "lane" else env_trial
    params, cond = TeacherParams.load(PARAMS), TrialConditions(race=RaceConfig(laps=laps))
    out.put("ready")  # imports done: racer.tune's workers pay them once a run, not once a trial
    go.wait()
    out.put([trial(params, port, cond).laps for _ in range(n)])


def measure(variant: str, trials: int, workers: int, laps: int, port: int) -> tuple[float, list]:
    """Trials per hour of ``workers`` long-lived processes: the clock starts once every worker has imported
    racer (as a racer.tune run's workers do once) and stops when the last trial ends."""
    ctx = mp.get_context("spawn")
    q, go = ctx.Queue(), ctx.Event()
    share = [trials // workers + (i < trials % workers) for i in range(workers)]
    procs = [ctx.Process(target=worker, args=(variant, port + i, share[i], laps, q, go)) for i in range(workers)]
    for p in procs:
        p.start()
    for _ in procs:
        assert q.get() == "ready"
    t0 = time.monotonic()
    go.set()
    results = [q.get() for _ in procs]
    for p in procs:
        p.join()
    return trials / ((time.monotonic() - t0) / 3600), [lap for r in results for lap in r]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=6, help="trials per variant and round")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--laps", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--port", type=int, default=3801)
    args = parser.parse_args()
    rates: dict[str, list[float]] = {"lane": [], "env": []}
    for r in range(args.rounds):
        for variant in (("lane", "env") if r % 2 == 0 else ("env", "lane")):
            rate, laps = measure(variant, args.trials, args.workers, args.laps, args.port)
            rates[variant].append(rate)
            print(f"round {r} {variant:4s}: {rate:6.0f} trials/hour; laps of its first trial {[round(x, 3) for x in laps[0]]}",
                  flush=True)  # fmt: skip
    lane, env = statistics.mean(rates["lane"]), statistics.mean(rates["env"])
    print(f"{args.workers} workers, {args.laps}-lap trials: lane {lane:.0f}/h, env {env:.0f}/h -> {lane / env:.2f}x")


if __name__ == "__main__":
    main()
