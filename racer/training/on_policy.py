"""The on-policy training loop: PPO (TorchRL's ClipPPOLoss with GAE) on a batched TorcsEnv.

Each batch, ``collector.envs`` TORCS instances (one ``TorcsEnv(num_envs=N)``,
ports ``env.port + i``) each drive ``loss.frames_per_batch / N`` steps of the
stochastic policy, resetting each car's race when its episode ends
(``step_and_maybe_reset``). GAE gives the advantages and value targets of the
batch (``(N, T)``, time last) once; then ``loss.epochs`` passes over it in
shuffled minibatches of ``loss.minibatch_size``, one Adam step each with the
gradients' norm clipped to ``loss.max_grad_norm``, on ``collector.update_threads``
torch threads (the instances wait, synchronous, while it learns). With ``loss.target_kl``
the passes end at the first minibatch whose approximate KL from the batch's
policy exceeds it (that minibatch takes no step; the ``updates`` counter shows
the steps taken).

The actor and value networks are :mod:`racer.models.ppo`'s (``model.distribution``
picks the action head); the observation may be normalised by the stack's
VecNorm (``transforms.vecnorm``), whose statistics the checkpoint keeps. At the
first batch end after every ``eval_every`` steps, a deterministic lap (the
distribution's ``deterministic_sample``) runs on a separate TORCS at
``env.port + N`` from the grid (without ``env.lead_in``) under the training stack's frozen statistics; each faster
one saves ``best_policy.pt``. The checkpoint (:mod:`racer.training.checkpoint`:
networks, optimiser, counters, random states, the stack's state; no replay)
is written every ``checkpoint_every`` steps (at a batch end) and at the end, after a last
evaluation of the final weights (unless no gradient step came after the last one; with
``loss.stop_at_lap`` the run ends at the first evaluation that laps);
``resume=`` continues from it with fresh races. With ``env.lead_in`` each training episode starts where a
proportional controller hands the car over along the lap; its laps are then no laps from the grid, and
``first_lap_steps`` stays unset (the evaluations measure the laps). With ``env.action_repeat=K`` a training step is
K ticks of one command; the evaluations drive tick by tick and send each command for K ticks
(``transforms.hold_ticks``), so their ticks are ticks.

Logs (:mod:`racer.training.logging`): ``metrics.csv`` once per batch (the loss
terms, entropy, KL, clip fraction, explained variance, the mean return of
the batch's finished episodes), ``episodes.csv``, ``laps.csv``, ``evals.csv``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import VecNormV2
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from tqdm import tqdm

from racer.laps import LapResult, drive, env_steps
from racer.keys import ACTION, DONE, END_REASON, EPISODE, IMAGE, LAP_TIME, NEXT, OBSERVATION, REWARD, SCR, TERMINATED
from racer.training.builders import build_ppo
from racer.training.collection import torch_threads
from racer.training.checkpoint import load_checkpoint, save_best_policy, save_checkpoint
from racer.training.logging import MetricsLogger
from racer.task import make_env

__all__ = ["PPOPolicy", "PPOTrainer", "gradient_step", "observation_norm"]

LOG_PROB = "action_log_prob"
KEEP = (OBSERVATION, ACTION, LOG_PROB, (NEXT, OBSERVATION), (NEXT, REWARD), (NEXT, DONE), (NEXT, TERMINATED),
        (NEXT, "truncated"))  # fmt: skip
SUMMED = ("loss_objective", "loss_critic", "loss_entropy")  # the terms a gradient step sums
LOSS_TERMS = (*SUMMED, "entropy", "kl_approx", "clip_fraction", "explained_variance")  # what learn() logs


class PPOTrainer:
    """Builds the batched env, networks, loss and optimiser from a run's settings, and runs the loop.

    Args:
        settings: a :class:`racer.training.config.RunSettings` with ``loss`` a PPOConfig.
        run_dir: the run's folder.
    """

    def __init__(self, settings, run_dir: Path) -> None:
        s = self.s = settings
        self.run_dir = Path(run_dir)
        self.envs = s.collector.envs
        self.env = make_env(s.env, s.transforms, s.track_cache, num_envs=self.envs)
        self.env.set_seed(s.seed)  # random_grid's draws (env i: seed + i)
        self.env.transform.train()
        self.actor, self.loss, self.value = build_ppo(s)
        self.keep = KEEP + ((IMAGE, (NEXT, IMAGE)) if s.transforms.image else ())  # what a batch holds
        self.update_threads = s.collector.gradient_threads(s.threads)
        p = s.loss
        self.gae = GAE(gamma=p.gamma, lmbda=p.lmbda, value_network=self.value, average_gae=False)
        self.optimisers = {"ppo": torch.optim.Adam(self.loss.parameters(), lr=p.lr)}
        self.counters = {"env_steps": 0, "updates": 0, "episodes": 0}
        self.logger = MetricsLogger(self.run_dir, s.logger.backend, s.logger.project, s.logger.log_every)
        self.eval_env = None
        self.eval_lap: float | None = None  # s, the last evaluation's lap (None: none)
        self.eval_distance: float | None = None  # m, the distance the last evaluation drove
        self.best_lap: float | None = None
        self.first_lap_steps: int | None = None  # env steps at the first training episode that completed a lap
        self.last_eval: int | None = None  # gradient steps at the last evaluation (the weights it measured)

    # -- collection -------------------------------------------------------------

    def collect(self, td: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase, list[float]]:
        """``frames_per_batch / envs`` steps of every env: the batch ``(envs, T)``, the next root, and the returns
        of the episodes that ended in it."""
        steps, returns = [], []
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            for _ in range(self.s.loss.frames_per_batch // self.envs):
                td, root = self.env.step_and_maybe_reset(self.actor(td))
                steps.append(td.select(*self.keep).clone())
                self._bookkeep(td[NEXT], returns)
                td = root
        return torch.stack(steps, dim=1), td, returns

    def _bookkeep(self, nxt: TensorDictBase, returns: list[float]) -> None:
        c = self.counters
        c["env_steps"] += self.envs
        laps, done = nxt[LAP_TIME].reshape(-1), nxt[DONE].reshape(-1)
        for i in torch.nonzero(laps > 0).flatten().tolist():
            self.logger.lap(c, float(laps[i]))
            if self.first_lap_steps is None and self.s.env.lead_in is None:  # (a lead-in's lap is no lap from the grid)
                self.first_lap_steps = c["env_steps"]
        for i in torch.nonzero(done).flatten().tolist():
            c["episodes"] += 1
            ret = float(nxt[EPISODE, "return"].reshape(-1)[i])
            returns.append(ret)
            self.logger.episode(c, ret, int(nxt[EPISODE, "ticks"].reshape(-1)[i]), int(nxt[END_REASON].reshape(-1)[i]),
                                end_m=float(nxt[SCR, "distFromStart"].reshape(-1)[i]))  # fmt: skip

    # -- learning ---------------------------------------------------------------

    def learn(self, batch: TensorDictBase) -> dict[str, float]:
        """GAE on ``batch`` (``(envs, T)``), then the epochs of minibatch steps, on ``collector.update_threads``
        torch threads (the TORCS instances wait for their next command meanwhile); the last minibatch's terms
        (with ``loss.target_kl``, the minibatch that ended the passes, if one did)."""
        p = self.s.loss
        opt = self.optimisers["ppo"]
        with torch_threads(self.update_threads):
            with torch.no_grad():
                self.gae(batch)
            flat = batch.reshape(-1)
            n = flat.shape[0]
            # each epoch's permutation drawn as it begins
            minibatches = (idx for _ in range(p.epochs) for idx in torch.randperm(n).split(p.minibatch_size))
            for idx in minibatches:
                out, stepped = gradient_step(self.loss, opt, flat[idx], p.max_grad_norm, p.target_kl)
                if not stepped:
                    break
                self.counters["updates"] += 1
        return _values(out, [k for k in LOSS_TERMS if k in out.keys()])

    # -- the loop ---------------------------------------------------------------

    def run(self) -> dict:
        s, c = self.s, self.counters
        bar = tqdm(total=s.total_steps, initial=c["env_steps"], desc=f"ppo/{s.model.distribution}", unit="step",
                   dynamic_ncols=True)  # fmt: skip
        try:
            if s.eval_every and c["env_steps"] == 0:
                self.record_evaluation(self.evaluate())
            td = self.env.reset()
            since = c["env_steps"]  # evaluations every eval_every steps from here (a resumed run's start too)
            while c["env_steps"] < s.total_steps and not (s.loss.stop_at_lap and self.eval_lap is not None):
                before = c["env_steps"]
                batch, td, returns = self.collect(td)
                terms = self.learn(batch)
                mean_return = sum(returns) / len(returns) if returns else ""
                self.logger.values(c, {**terms, "episodes_in_batch": len(returns), "mean_return": mean_return})
                bar.update(c["env_steps"] - before)
                if s.eval_every and c["env_steps"] - since >= s.eval_every:
                    self.record_evaluation(self.evaluate())
                    since = c["env_steps"]
                bar.set_postfix(self._postfix(mean_return))
                if s.checkpoint_every and c["env_steps"] // s.checkpoint_every > before // s.checkpoint_every:
                    self.checkpoint()
            if s.eval_every and self.last_eval != c["updates"]:  # the last weights, measured as the others were
                self.record_evaluation(self.evaluate())
            self.checkpoint()
        finally:
            bar.close()
            self.close()
        return {**c, "first_lap_steps": self.first_lap_steps, "best_eval_lap": self.best_lap}

    def close(self) -> None:
        """Stop the envs' TORCS (their work folders go with them) and close the logs; :meth:`run` ends with it."""
        self.logger.close()
        self.env.close()
        if self.eval_env is not None:
            self.eval_env.close()

    def _postfix(self, mean_return) -> dict[str, str]:
        out = {"return": f"{mean_return:.1f}"} if mean_return != "" else {}
        if self.eval_lap is not None:
            out["eval_lap"] = f"{self.eval_lap:.2f} s"
        elif self.eval_distance is not None:
            out["eval"] = f"{self.eval_distance:.0f} m"
        return out

    # -- evaluation ---------------------------------------------------------------

    def evaluate(self) -> LapResult:
        """One deterministic attempt at a lap on the evaluation TORCS (``env.port + envs``; no start noise), the observation
        normalised by the training stack's statistics of now (:func:`observation_norm`)."""
        if self.eval_env is None:
            env = self.s.env  # tick by tick, the training env's commands held (ticks and telemetry count ticks)
            cfg = replace(env, port=env.port + self.envs, lead_in=None, action_repeat=1)
            stack = replace(self.s.transforms, vecnorm=False, start_noise=0.0, hold_ticks=env.action_repeat)
            self.eval_env = make_env(cfg, stack, self.s.track_cache)
        policy = PPOPolicy(self.actor, observation_norm(self.env))
        return drive(env_steps(self.eval_env, policy), laps=1, max_ticks=self.s.eval_max_ticks)

    def record_evaluation(self, result: LapResult) -> None:
        """Log an evaluation (:meth:`evaluate`'s attempt); a lap faster than every earlier one saves the actor as
        ``best_policy.pt``."""
        lap = result.first_lap
        self.eval_lap, self.eval_distance, self.last_eval = lap, result.distance, self.counters["updates"]
        self.logger.evaluation(self.counters, {self.s.env.race.track: result})
        if lap is not None and (self.best_lap is None or lap < self.best_lap):
            self.best_lap = lap
            extra = {"obs_norm": observation_norm(self.env)}
            save_best_policy(self.run_dir, self.loss, lap, self.counters["env_steps"], extra)

    # -- checkpoints ----------------------------------------------------------------

    def checkpoint(self):
        """Write ``checkpoint/`` atomically: networks, optimiser, counters, random states, the stack's state."""
        extra = {"transforms": self.env.transform.state_dict(), "obs_norm": observation_norm(self.env),
                 "first_lap_steps": self.first_lap_steps, "grids": self.env.base_env.grid_rng_state(),
                 "last_eval": self.last_eval}  # fmt: skip
        return save_checkpoint(self.run_dir, self.loss, self.optimisers, self.counters, None, self.best_lap, extra)

    def restore(self) -> None:
        """Load ``checkpoint/`` (the stack's statistics too) and cut the logs back to its step count."""
        state = load_checkpoint(self.run_dir, self.loss, self.optimisers, self.counters)
        self.best_lap = state.get("best_lap")
        self.first_lap_steps = state.get("first_lap_steps")
        self.last_eval = state.get("last_eval")
        self.env.transform.load_state_dict(state["transforms"])
        if "grids" in state:  # (checkpoints of older runs have none)
            self.env.base_env.set_grid_rng_state(state["grids"])
        self.logger.truncate(self.counters["env_steps"])


_REFUSED = ("the step is refused, so the weights stay as they were (a log-prob ratio that overflows is the usual "
            "cause). The run's last checkpoint holds its weights before this; a new run with a smaller loss.lr or "
            "another model.distribution may avoid it")


def _values(out: TensorDictBase, keys) -> dict[str, float]:
    return {k: float(out[k].detach()) for k in keys}


def gradient_step(loss: ClipPPOLoss, opt: torch.optim.Optimizer, minibatch: TensorDictBase, max_grad_norm: float,
                  max_kl: float | None = None) -> tuple[TensorDictBase, bool]:  # fmt: skip
    """One Adam step of ``loss`` on ``minibatch`` (with its advantages and value targets): the objective, value
    and entropy terms summed (:func:`racer.training.builders.build_ppo` always computes the entropy), the
    gradients' norm clipped to ``max_grad_norm``.

    Returns:
        The loss's outputs, and whether the step was taken: not where ``max_kl`` (nats) is given and the loss's
        ``kl_approx`` on ``minibatch`` exceeds it.

    Raises:
        ValueError: the loss or its gradients are not finite; the step is not taken, so the weights stay finite.
    """
    out = loss(minibatch)
    if max_kl is not None and float(out["kl_approx"]) > max_kl:
        return out, False
    opt.zero_grad(set_to_none=True)
    total = sum(out[k] for k in SUMMED)
    if not torch.isfinite(total):
        raise ValueError(f"the PPO loss is not finite {_values(out, SUMMED)}: {_REFUSED}")
    total.backward()
    norm = torch.nn.utils.clip_grad_norm_(loss.parameters(), max_grad_norm)
    if not torch.isfinite(norm):
        raise ValueError(f"the PPO loss's gradient norm is {float(norm)} (loss {_values(out, SUMMED)}): {_REFUSED}")
    opt.step()
    return out, True


def observation_norm(env) -> dict[str, torch.Tensor] | None:
    """The VecNorm statistics of ``env``'s stack now, ``{"loc", "scale"}`` (``(obs_dim,)``; the observation
    becomes ``(x - loc) / scale``), bias-corrected as VecNorm applies them; None without a VecNorm or before its
    first update."""
    norm = next((t for t in env.transform if isinstance(t, VecNormV2)), None)
    if norm is None or norm._loc is None or int(norm._count[OBSERVATION]) == 0:
        return None
    loc, scale = norm._get_loc_scale()
    return {"loc": loc[OBSERVATION].detach().clone(), "scale": scale[OBSERVATION].detach().clone()}


class PPOPolicy:
    """A PPO actor as a deterministic policy ``td -> td``: the observation normalised by ``obs_norm``
    (:func:`observation_norm`; None: as it comes), the distribution's ``deterministic_sample`` as ``"action"``,
    and with ``pedals`` (a :class:`racer.transforms.steer_task.ConstantSpeed`) the steer made into the aids'
    (steer, accel-brake)."""

    def __init__(self, actor, obs_norm: dict | None = None, pedals=None) -> None:
        self.actor, self.obs_norm, self.pedals = actor, obs_norm, pedals

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        if self.obs_norm is not None:
            td.set(OBSERVATION, (td.get(OBSERVATION) - self.obs_norm["loc"]) / self.obs_norm["scale"])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = self.actor(td)
        return self.pedals._inv_call(td) if self.pedals is not None else td
