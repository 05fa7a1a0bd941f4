"""The off-policy training loop for SAC and residual SAC on TorcsEnv.

Schedules (``collector.schedule``):
  per_step           ``utd`` gradient steps after every environment step;
  between_episodes   collect a whole episode while the car drives, then ``utd``
                     gradient steps per collected step while it is parked
                     (seed 004, section 4.3, item 5).
Transitions go to a replay buffer on memmap storage in the run folder. A
checkpoint (networks, optimisers, buffer, counters, random states) is written
atomically every ``checkpoint_every`` steps and at the end; ``resume`` loads
the last one, so the buffer holds exactly the transitions its counters count.
Each evaluation lap faster than the earlier ones also saves the actor as
``best_policy.pt`` (``python -m racer.evaluate policy=run run=DIR run_weights=best``).
"""

from __future__ import annotations

import random
import shutil
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp
from torchrl.modules import ProbabilisticActor
from tqdm import tqdm

from racer.atomic import atomic_dir, atomic_path
from racer.envs import TorcsEnv
from racer.losses import LinearDecay, ResidualSACLoss, SACLoss, soft_update
from racer.models import Student
from racer.models.actor_critic import make_actor, make_critic
from racer.models.residual import make_residual_actor, student_base
from racer.training.logging import MetricsLogger
from racer.transforms import build_transforms
from racer.transforms.observation import SIZES

KEEP = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"), ("next", "terminated"))
SCHEDULES = ("per_step", "between_episodes")
BEST_POLICY = "best_policy.pt"  # the actor of the fastest evaluation lap: {"actor", "lap_time", "env_steps"}


def build_actor_and_loss(s) -> tuple[ProbabilisticActor, SACLoss]:
    """The actor (SAC, or residual on the frozen base ``s.base``) and its loss, from a run's settings."""
    obs_dim = SIZES[s.transforms.stage]
    critic = make_critic(obs_dim, s.hidden)
    if s.loss == "residual_sac":
        actor = make_residual_actor(student_base(Student.load(s.base)), obs_dim, s.delta, s.hidden)
        loss = ResidualSACLoss(
            actor, critic, alpha_n=s.alpha_n, beta=LinearDecay(s.beta_start, 0.0, s.beta_steps), gamma=s.gamma,
            alpha_init=s.alpha_init, fixed_alpha=s.fixed_alpha,
        )  # fmt: skip
        return actor, loss
    actor = make_actor(obs_dim, s.hidden)
    return actor, SACLoss(actor, critic, gamma=s.gamma, alpha_init=s.alpha_init, fixed_alpha=s.fixed_alpha)


class OffPolicyTrainer:
    """Builds env, networks, loss, optimisers and buffer from a run's settings, and runs the loop.

    Args:
        settings: a :class:`racer.training.config.RunSettings`.
        run_dir: the run's folder (Hydra's output folder, or the one being resumed).
    """

    def __init__(self, settings, run_dir: Path) -> None:
        s = self.s = settings
        if s.schedule not in SCHEDULES:
            raise ValueError(f"collector.schedule={s.schedule!r}: choose one of {SCHEDULES}")
        self.run_dir = Path(run_dir)
        self.env = TransformedEnv(TorcsEnv(s.env), build_transforms(s.transforms))
        self.env.transform.train()
        obs_dim = SIZES[s.transforms.stage]
        self.actor, self.loss = build_actor_and_loss(s)
        self.updater = soft_update(self.loss, s.tau)
        self.optimisers = {
            "actor": torch.optim.Adam(self.loss.actor_network_params.values(True, True), lr=s.lr),
            "critic": torch.optim.Adam(self.loss.qvalue_network_params.values(True, True), lr=s.lr),
        }
        if not s.fixed_alpha:
            self.optimisers["alpha"] = torch.optim.Adam([self.loss.log_alpha], lr=s.lr)
        self.demo = _demo_observations(s.demo, obs_dim) if s.loss == "residual_sac" else None
        self.buffer = self._new_buffer()
        self.counters = {"env_steps": 0, "updates": 0, "episodes": 0}
        self.logger = MetricsLogger(self.run_dir, s.logger_backend, s.project, s.log_every)
        self.last_lap: float | None = None  # s, the last training lap
        self.eval_lap: float | None = None  # s, the last evaluation's lap (None: no lap)
        self.best_lap: float | None = None  # s, the best evaluation lap so far (its actor: BEST_POLICY)

    def _postfix(self) -> dict[str, str]:
        """The progress bar's figures: last training lap and last evaluation lap."""
        laps = {"last_lap": self.last_lap, "eval_lap": self.eval_lap}
        return {k: f"{v:.2f} s" for k, v in laps.items() if v is not None}

    def _new_buffer(self) -> TensorDictReplayBuffer:
        storage = LazyMemmapStorage(self.s.replay_size, scratch_dir=self.run_dir / "replay")
        return TensorDictReplayBuffer(storage=storage, batch_size=self.s.batch_size)

    # -- learning ------------------------------------------------------------

    def update(self, n: int) -> TensorDictBase | None:
        out = None
        for _ in range(n):
            batch = self.buffer.sample()
            if self.demo is not None:
                self.loss.set_step(self.counters["env_steps"])
                batch["demo_observation"] = self.demo[torch.randint(len(self.demo), (self.s.batch_size,))]
            out = self.loss(batch)
            for opt in self.optimisers.values():
                opt.zero_grad()
            total = out["loss_actor"] + out["loss_qvalue"] + (out["loss_alpha"] if "alpha" in self.optimisers else 0)
            total.backward()
            for opt in self.optimisers.values():
                opt.step()
            self.updater.step()
            self.counters["updates"] += 1
        return out

    # -- the loop ------------------------------------------------------------

    def act(self, td: TensorDictBase) -> TensorDictBase:
        """Warm-up: uniform random actions for sac; the untrained residual (base plus noise) for residual_sac."""
        if self.s.loss == "sac" and self.counters["env_steps"] < self.s.warmup_steps:
            return td.set("action", torch.rand(2) * 2 - 1)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            return self.actor(td)

    def run(self) -> dict:
        s, c = self.s, self.counters
        bar = tqdm(total=s.total_steps, initial=c["env_steps"], desc=s.loss, unit="step", dynamic_ncols=True)
        try:
            if s.eval_every and c["env_steps"] == 0:  # the curve starts at the untrained policy
                self.record_evaluation(self.evaluate())
            td = self.env.reset()
            episode_return, episode_steps, out, eval_due = 0.0, 0, None, False
            while c["env_steps"] < s.total_steps:
                td = self.env.step(self.act(td))
                self.buffer.add(td.select(*KEEP).clone())
                nxt = td["next"]
                c["env_steps"] += 1
                episode_steps += 1
                episode_return += nxt["reward"].item()
                bar.update(1)
                learning = c["env_steps"] >= s.warmup_steps and len(self.buffer) >= s.batch_size
                if learning and s.schedule == "per_step":
                    out = self.update(s.utd)
                if nxt["lap_time"].item() > 0:
                    self.last_lap = nxt["lap_time"].item()
                    self.logger.lap(c, self.last_lap)
                    bar.set_postfix(self._postfix())
                eval_due |= bool(s.eval_every) and c["env_steps"] % s.eval_every == 0
                if nxt["done"].item():
                    c["episodes"] += 1
                    self.logger.episode(c, episode_return, episode_steps, nxt["end_reason"].item())
                    if learning and s.schedule == "between_episodes":
                        out = self.update(episode_steps * s.utd)
                    if eval_due:  # at an episode's end, so no training episode is cut short
                        self.record_evaluation(self.evaluate())
                        bar.set_postfix(self._postfix())
                        eval_due = False
                    episode_return, episode_steps = 0.0, 0
                    td = self.env.reset()
                else:
                    td = step_mdp(td)
                if out is not None and c["env_steps"] % s.log_every == 0:
                    self.logger.losses(c, out, self.q_mean())
                if s.checkpoint_every and c["env_steps"] % s.checkpoint_every == 0:
                    self.checkpoint()
            self.checkpoint()
        finally:
            bar.close()
            self.logger.close()
            self.env.close()
        return dict(c)

    def record_evaluation(self, lap: float | None) -> None:
        """Log an evaluation; a lap faster than every earlier one saves the actor as ``best_policy.pt``."""
        self.eval_lap = lap
        self.logger.evaluation(self.counters, lap)
        if lap is not None and (self.best_lap is None or lap < self.best_lap):
            self.best_lap = lap
            actor = self.loss.actor_network_params.data.flatten_keys(".").to_dict()
            with atomic_path(self.run_dir / BEST_POLICY) as tmp:
                torch.save({"actor": actor, "lap_time": lap, "env_steps": self.counters["env_steps"]}, tmp)

    @torch.no_grad()
    def q_mean(self) -> float:
        """Mean of the first critic over a fresh batch (for the logs)."""
        batch = self.buffer.sample().select("observation", "action")
        with self.loss.qvalue_network_params[0].to_module(self.loss.qvalue_network):
            return self.loss.qvalue_network(batch)["state_action_value"].mean().item()

    def evaluate(self) -> float | None:
        """One deterministic episode (mean action, no steer noise); its first lap time or None."""
        self.env.transform.eval()
        try:
            td = self.env.reset()
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                for _ in range(self.s.eval_max_ticks):
                    td = self.env.step(self.actor(td))
                    nxt = td["next"]
                    if nxt["lap_time"].item() > 0:
                        return nxt["lap_time"].item()
                    if nxt["done"].item():
                        return None
                    td = step_mdp(td)
            return None
        finally:
            self.env.transform.train()

    # -- checkpoints -----------------------------------------------------------

    def checkpoint(self) -> Path:
        """Write ``checkpoint/`` atomically: a complete new folder renamed over the old one."""
        final = self.run_dir / "checkpoint"
        with atomic_dir(final) as tmp:
            torch.save(
                {
                    "loss": self.loss.state_dict(),
                    "optimisers": {k: o.state_dict() for k, o in self.optimisers.items()},
                    "counters": dict(self.counters),
                    "best_lap": self.best_lap,
                    "rng": _rng_state(),
                    "time": time.time(),
                },
                tmp / "state.pt",
            )
            self.buffer.dumps(tmp / "replay")
        return final

    def restore(self) -> None:
        """Load ``checkpoint/``: networks, optimisers, counters, random states and the buffer."""
        folder = self.run_dir / "checkpoint"
        if not (folder / "state.pt").is_file():
            raise FileNotFoundError(f"resume: {folder} holds no checkpoint (state.pt); was the run started?")
        state = torch.load(folder / "state.pt", weights_only=True)
        self.loss.load_state_dict(state["loss"])
        for k, o in self.optimisers.items():
            o.load_state_dict(state["optimisers"][k])
        self.counters.update(state["counters"])
        self.best_lap = state.get("best_lap")
        _set_rng_state(state["rng"])
        # the checkpoint's copy of the buffer is authoritative: drop the scratch storage of the killed run
        shutil.rmtree(self.run_dir / "replay", ignore_errors=True)
        self.buffer = self._new_buffer()
        self.buffer.loads(folder / "replay")


def _demo_observations(folder: Path, obs_dim: int) -> torch.Tensor:
    """The ``observation`` column (``(N, obs_dim)``) of a distillation ``dataset/`` folder: D_demo of Eq. 6."""
    obs = TensorDict.load_memmap(folder)["observation"]
    if obs.ndim != 2 or obs.shape[1] != obs_dim or len(obs) == 0:
        raise SystemExit(f"loss.demo={folder}: observations of shape {tuple(obs.shape)}, the run needs (N, {obs_dim}); "
                         "use the dataset of a distillation run with the same transforms.stage")  # fmt: skip
    return obs.clone()


def _rng_state() -> dict:
    """torch, numpy and Python random states, in types ``torch.load(weights_only=True)`` accepts."""
    _, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
                  "cached": float(cached)},  # fmt: skip
        "python": random.getstate(),
    }


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
