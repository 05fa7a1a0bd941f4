"""One Stable-Baselines3 SAC run on racer/TorcsDrive-v0, logged as racer.train logs a run (the SB3 side of
``experiments/sb3_baseline.py``).

    python experiments/sb3_sac.py hydra.run.dir=FOLDER env.port=3401 seed=0 total_steps=20000 \\
        eval_every=2000 warmup_steps=2000

The env is the one ``python -m racer.train +exp=sac`` trains on: the same TORCS race (2 laps of corkscrew),
transform stack (seed 004's aids, Table 1's observation, previous-steer noise in training), reward and end
predicates, through :class:`racer.task.gym.TorcsDriveEnv` on ``env.port``. SAC gets racer's settings
where SB3 has them: Adam 3e-4, batch 256, tau 0.005, gamma 0.99, one gradient step per env step after
``warmup_steps`` uniform random ones, automatic entropy from alpha 1 to target -2, replay of every step,
256-256-128 networks (SB3's MlpPolicy has no LayerNorm; racer's trunks do). Evaluation: before learning and
at the first episode end after every ``eval_every`` steps and at the end (where gradient steps came after the
last), one deterministic standing-start lap (at most
``eval_max_ticks`` ticks) on a second TORCS on ``env.port + 1``, steer noise off. Writes ``episodes.csv``,
``laps.csv`` and ``evals.csv`` with :class:`racer.training.logging.MetricsLogger` (the same columns, with
``wall_s``) and ``summary.json`` (counters, best evaluation lap, wall seconds). torch runs on one thread,
as racer.train's ``threads=1`` (TORCS needs the other core).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402

from racer.envs import EndReason  # noqa: E402  (racer.envs registers racer/TorcsDrive-v0)
from racer.laps import LapResult  # noqa: E402

ARGS = {"hydra.run.dir": str, "env.port": int, "seed": int, "total_steps": int, "eval_every": int,
        "warmup_steps": int, "eval_max_ticks": int}  # fmt: skip
DEFAULTS = {"seed": 0, "total_steps": 20_000, "eval_every": 2_000, "warmup_steps": 2_000, "eval_max_ticks": 6_000}


def parse(argv: list[str]) -> dict:
    """``key=value`` arguments of :data:`ARGS` (as racer's Hydra commands take them); errors name the key."""
    out = dict(DEFAULTS)
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep or key not in ARGS:
            raise SystemExit(f"error: {arg!r}: give key=value with key one of {sorted(ARGS)}")
        out[key] = ARGS[key](value)
    missing = sorted({"hydra.run.dir", "env.port"} - set(out))
    if missing:
        raise SystemExit(f"error: give {missing}")
    return out


def lap(env: gym.Env, model, max_ticks: int) -> LapResult:
    """One deterministic attempt at a standing-start lap (racer.train's evaluation), within ``max_ticks``."""
    obs, _ = env.reset()
    result = LapResult(wanted=1)
    for _ in range(max_ticks):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        result.ticks, result.distance = result.ticks + 1, info["distance"]
        if info["lap_time"] > 0:
            result.laps.append(info["lap_time"])
            break
        if terminated or truncated:
            result.end_reason = EndReason[info["end_reason"]]
            break
    return result


def main() -> None:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from racer.training.logging import MetricsLogger
    from racer.training.config import TrainConfig

    a = parse(sys.argv[1:])
    torch.set_num_threads(1)
    run_dir = Path(a["hydra.run.dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    race = TrainConfig().race  # racer.train's default race
    env = gym.make("racer/TorcsDrive-v0", port=a["env.port"], race=race)
    eval_env = gym.make("racer/TorcsDrive-v0", port=a["env.port"] + 1, race=race, transforms={"steer_noise": 0.0})
    logger = MetricsLogger(run_dir)
    model = SAC("MlpPolicy", env, learning_rate=3e-4, buffer_size=a["total_steps"], learning_starts=a["warmup_steps"],
                batch_size=256, tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, ent_coef="auto_1.0",
                policy_kwargs={"net_arch": [256, 256, 128]}, seed=a["seed"], device="cpu", verbose=0)  # fmt: skip

    class Log(BaseCallback):
        """racer.train's rows: episodes, laps, and evaluation laps at episode ends."""

        def __init__(self) -> None:
            super().__init__()
            self.episodes, self.ret, self.length, self.eval_due, self.best = 0, 0.0, 0, False, None
            self.evaluated: int | None = None  # gradient steps at the last evaluation

        def counters(self) -> dict:
            return {"env_steps": self.num_timesteps, "updates": self.model._n_updates, "episodes": self.episodes}

        def evaluate(self) -> None:
            attempt = lap(eval_env, self.model, a["eval_max_ticks"])
            t = attempt.first_lap
            self.best = t if t is not None and (self.best is None or t < self.best) else self.best
            self.evaluated = self.model._n_updates
            logger.evaluation(self.counters(), {race.track: attempt})

        def _on_training_start(self) -> None:
            if a["eval_every"]:
                self.evaluate()

        def _on_step(self) -> bool:
            info, done = self.locals["infos"][0], bool(self.locals["dones"][0])
            self.ret += float(self.locals["rewards"][0])
            self.length += 1
            if info["lap_time"] > 0:
                logger.lap(self.counters(), info["lap_time"])
            self.eval_due |= bool(a["eval_every"]) and self.num_timesteps % a["eval_every"] == 0
            if done:
                self.episodes += 1
                logger.episode(self.counters(), self.ret, self.length, EndReason[info["end_reason"]].value)
                self.ret, self.length = 0.0, 0
                if self.eval_due:
                    self.evaluate()
                    self.eval_due = False
            return True

        def _on_training_end(self) -> None:
            if a["eval_every"] and self.evaluated != self.model._n_updates:  # the final weights, as racer.train does
                self.evaluate()

    log = Log()
    t0 = time.monotonic()
    try:
        model.learn(total_timesteps=a["total_steps"], callback=log, progress_bar=False)
    finally:
        logger.close()
        env.close()
        eval_env.close()
    summary = {**log.counters(), "best_eval_lap": log.best, "wall_s": round(time.monotonic() - t0, 1)}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"done: {summary}; files in {run_dir}")


if __name__ == "__main__":
    main()
