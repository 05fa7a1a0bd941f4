"""The off-policy training loop for SAC and residual SAC on TorcsEnv.

Schedules (``collector.schedule``):
  per_step           ``utd`` gradient steps after every environment step;
  between_episodes   collect a whole episode while the car drives, then ``utd``
                     gradient steps per collected step while it is parked
                     (seed 004, section 4.3, item 5);
  ray                ``utd`` gradient steps after every step received from
                     the TORCS workers of a Ray cluster, which drive on
                     meanwhile (:mod:`racer.training.distributed`); the env
                     here drives the evaluation laps only.
The actor, loss, optimisers and replay buffer come from
:mod:`racer.training.builders`; they live on ``device`` (the env and the
buffer's storage on the CPU; the actor acts through
:class:`racer.training.device.OnDevice`), and the gradient steps run on
``collector.update_threads`` torch threads. With ``tracks=[...]`` the run drives one
TORCS per track (ports ``env.port + i``): episodes rotate over the tracks (episode k on track k mod n, so a
resumed run goes on with the next one), every evaluation laps each track (``evals.csv``: ``lap_time/TRACK``,
``distance/TRACK`` and ``end/TRACK`` per track, ``lap_time`` their mean when every track lapped) and
``best_policy.pt`` is the best mean.
Transitions go to the buffer, on memmap
storage in the run folder's ``replay/``; it keeps ``KEEP`` of each step. A
checkpoint (:mod:`racer.training.checkpoint`: networks, optimisers, buffer,
counters, random states) is written atomically every ``checkpoint_every`` steps
and at the end, after a last evaluation of the final weights (unless no gradient
step came after the last one); ``resume`` loads the last one, so the buffer holds exactly the
transitions its counters count. Each evaluation lap faster than the earlier
ones also saves the actor as ``best_policy.pt``
(``python -m racer.evaluate policy=run run=DIR run_weights=best``). With
``select_races=N`` (in traffic) each evaluation also races N races from the
last grid slot (:func:`racer.evaluation.races.selection_races`, files in
``selection/STEPS/``, totals in ``evals.csv``), and ``best_policy.pt`` is the
best of those instead (most finished, least damage, best position).
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from racer.envs.step import advance
from racer.laps import LapResult, drive, env_steps, mean_lap
from racer.evaluation.races import selection_key, selection_races
from racer.keys import ACTION, DONE, END_REASON, EPISODE, LAP_TIME, NEXT, OBSERVATION, REWARD, SCR, TERMINATED
from racer.losses import soft_update
from racer.training.device import OnDevice
from racer.training.checkpoint import load_checkpoint, load_replay, save_best_policy, save_checkpoint
from racer.training.builders import build_actor_and_loss, demo_observations, make_optimisers, make_replay_buffer
from racer.training.collection import torch_threads
from racer.training.logging import MetricsLogger
from racer.warmup import track_model
from racer.training.update import SACUpdate
from racer.task import make_env

KEEP = (OBSERVATION, ACTION, (NEXT, OBSERVATION), (NEXT, REWARD), (NEXT, DONE), (NEXT, TERMINATED))


class OffPolicyTrainer:
    """Builds env, networks, loss, optimisers and buffer from a run's settings, and runs the loop.

    Args:
        settings: a :class:`racer.training.config.RunSettings`.
        run_dir: the run's folder (Hydra's output folder, or the one being resumed).
    """

    def __init__(self, settings, run_dir: Path) -> None:
        s = self.s = settings
        self.run_dir = Path(run_dir)
        self.races = s.races or (s.env.race,)
        self.envs = [make_env(replace(s.env, race=race, port=s.env.port + i), s.transforms, s.track_cache)
                     for i, race in enumerate(self.races)]  # fmt: skip
        for i, env in enumerate(self.envs):
            env.set_seed(s.seed + i)  # random_grid's draws (track i: seed + i)
            env.transform.train()
        obs_dim = s.transforms.observation.size
        self.device = torch.device(s.device)
        self.actor, self.loss = build_actor_and_loss(s)
        self.loss.to(self.device)  # the actor's parameters too: the loss shares them
        self.policy = OnDevice(self.actor, self.device)
        self.updater = soft_update(self.loss, s.loss.tau)
        self.optimisers = make_optimisers(self.loss, s.loss.lr, s.loss.fixed_alpha, fused=s.loss.compile)
        self.learner = SACUpdate(
            self.loss, self.optimisers, self.updater, s.replay.batch_size, device=self.device, compile=s.loss.compile
        )
        self.update_threads = s.collector.gradient_threads(s.threads)
        self.demo = demo_observations(s.demo, obs_dim) if s.loss.name == "residual_sac" else None
        self.buffer = self._new_buffer()
        self.counters = {"env_steps": 0, "updates": 0, "episodes": 0}
        self.logger = MetricsLogger(self.run_dir, s.logger.backend, s.logger.project, s.logger.log_every)
        self.last_lap: float | None = None  # s, the last training lap
        self.eval_lap: float | None = None  # s, the last evaluation's lap, the mean over the tracks (None: no lap)
        self.best_lap: float | None = None  # s, the best evaluation lap so far (its actor: BEST_POLICY)
        self.last_eval: int | None = None  # gradient steps at the last evaluation (the weights it measured)
        self.best_selection: dict | None = None  # with select_races: the best evaluation's (its actor: BEST_POLICY)
        self.track = None  # the track model of the selection races' preview (built at the first)

    @property
    def env(self):
        """The first track's env (the only one without ``tracks``)."""
        return self.envs[0]

    def _postfix(self) -> dict[str, str]:
        """The progress bar's figures: last training lap and last evaluation lap."""
        laps = {"last_lap": self.last_lap, "eval_lap": self.eval_lap}
        return {k: f"{v:.2f} s" for k, v in laps.items() if v is not None}

    def _new_buffer(self) -> TensorDictReplayBuffer:
        return make_replay_buffer(self.s.replay.size, self.s.replay.batch_size, self.run_dir / "replay")

    # -- learning ------------------------------------------------------------

    def update(self, n: int) -> TensorDictBase | None:
        """``n`` gradient steps (:class:`racer.training.update.SACUpdate`); the last step's loss outputs, still tensors.

        Raises:
            ValueError: the last step's loss is not finite (:meth:`SACUpdate.check_finite`).
        """
        out = None
        if n < 1:
            return out
        if self.demo is not None:
            self.loss.set_step(self.counters["env_steps"])
        with torch_threads(self.update_threads):
            for _ in range(n):
                out = self.learner(self.buffer, self.demo)
                self.counters["updates"] += 1
        SACUpdate.check_finite(out, self.counters["updates"])
        return out

    # -- the loop ------------------------------------------------------------

    def act(self, td: TensorDictBase) -> TensorDictBase:
        """Warm-up: uniform random actions for sac; the untrained residual (base plus noise) for residual_sac."""
        if self.s.loss.name == "sac" and self.counters["env_steps"] < self.s.collector.warmup_steps:
            return td.set(ACTION, torch.rand(2) * 2 - 1)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            return self.policy(td)

    def transitions(self) -> Iterator[TensorDictBase]:
        """The transitions to learn from, one at a time (each with its ``"next"``): driven here on the run's env,
        or under ``collector=ray`` received from the Ray workers (:mod:`racer.training.distributed`)."""
        if self.s.collector.schedule == "ray":
            from racer.training.distributed import ray_transitions

            steps = self.s.total_steps - self.counters["env_steps"]
            warmup = self.s.collector.warmup_steps - self.counters["env_steps"] if self.s.loss.name == "sac" else 0
            yield from ray_transitions(self.s, self.actor, steps, max(warmup, 0))
            return
        while True:  # one episode after another, the tracks in turn
            env = self.envs[self.counters["episodes"] % len(self.envs)]
            td = env.reset()
            while True:
                td = env.step(self.act(td))
                yield td
                if td[NEXT][DONE].item():
                    break
                td = advance(td)

    def run(self) -> dict:
        s, c = self.s, self.counters
        bar = tqdm(total=s.total_steps, initial=c["env_steps"], desc=s.loss.name, unit="step", dynamic_ncols=True)
        transitions = self.transitions()
        try:
            if s.eval_every and c["env_steps"] == 0:  # the curve starts at the untrained policy
                self.record_evaluation(self.evaluate(), self.selection())
            out, eval_due = None, False
            while c["env_steps"] < s.total_steps:
                td = next(transitions)
                self.buffer.add(td.select(*KEEP).clone())
                nxt = td[NEXT]
                c["env_steps"] += 1
                bar.update(1)
                learning = c["env_steps"] >= s.collector.warmup_steps and len(self.buffer) >= s.replay.batch_size
                if learning and s.collector.schedule != "between_episodes":
                    out = self.update(s.collector.utd)
                if nxt[LAP_TIME].item() > 0:
                    self.last_lap = nxt[LAP_TIME].item()
                    self.logger.lap(c, self.last_lap)
                    bar.set_postfix(self._postfix())
                eval_due |= bool(s.eval_every) and c["env_steps"] % s.eval_every == 0
                if nxt[DONE].item():
                    c["episodes"] += 1
                    steps = int(nxt[EPISODE, "ticks"].item())
                    track = self.races[(c["episodes"] - 1) % len(self.races)].track  # the track it drove
                    self.logger.episode(c, nxt[EPISODE, "return"].item(), steps, nxt[END_REASON].item(), track,
                                        nxt[SCR, "distFromStart"].item())  # fmt: skip
                    if learning and s.collector.schedule == "between_episodes":
                        out = self.update(steps * s.collector.utd)
                    if eval_due:  # at an episode's end, so no training episode is cut short
                        self.record_evaluation(self.evaluate(), self.selection())
                        bar.set_postfix(self._postfix())
                        eval_due = False
                if out is not None and c["env_steps"] % s.logger.log_every == 0:
                    self.logger.losses(c, out, self.q_mean())
                if s.checkpoint_every and c["env_steps"] % s.checkpoint_every == 0:
                    self.checkpoint()
            final = bool(s.eval_every) and self.last_eval != c["updates"]
            if final:  # the last weights are measured as every evaluation was
                self.record_evaluation(self.evaluate(), self.selection())
            if final or not (s.checkpoint_every and c["env_steps"] % s.checkpoint_every == 0):
                self.checkpoint()  # the end, unless the loop's last step just wrote it
        finally:
            transitions.close()
            bar.close()
            self.close()
        return {**c, "best_eval_lap": self.best_lap}

    def close(self) -> None:
        """Stop the envs' TORCS (their work folders go with them) and close the logs; :meth:`run` ends with it."""
        self.logger.close()
        for env in self.envs:
            env.close()

    def record_evaluation(self, results: dict[str, LapResult], selection: dict | None = None) -> None:
        """Log an evaluation (:meth:`evaluate`'s attempt per track); a mean lap over the tracks faster than every
        earlier one saves the actor as ``best_policy.pt``, or with ``selection`` (:meth:`selection`) a better
        selection result than every earlier one. Without a lap on every track there is no mean."""
        lap = mean_lap(results.values())
        self.eval_lap, self.last_eval = lap, self.counters["updates"]
        self.logger.evaluation(self.counters, results, selection)
        faster = lap is not None and (self.best_lap is None or lap < self.best_lap)
        if faster:
            self.best_lap = lap
        better = faster
        if selection is not None:
            better = self.best_selection is None or selection_key(selection) < selection_key(self.best_selection)
            if better:
                self.best_selection = selection
        if better:
            save_best_policy(self.run_dir, self.loss, lap, self.counters["env_steps"],
                             extra={"selection": selection} if selection is not None else None)  # fmt: skip

    @torch.no_grad()
    def q_mean(self) -> float:
        """Mean of the first critic over a fresh batch (for the logs)."""
        batch = self.buffer.sample().select(OBSERVATION, ACTION).to(self.device)
        with self.loss.qvalue_network_params[0].to_module(self.loss.qvalue_network):
            return self.loss.qvalue_network(batch)["state_action_value"].mean().item()

    def evaluate(self) -> dict[str, LapResult]:
        """One deterministic attempt at a lap on each track (mean action, no steer noise); track -> the attempt."""
        laps = {}
        for race, env in zip(self.races, self.envs):
            env.transform.eval()
            try:
                with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                    laps[race.track] = drive(env_steps(env, self.policy), laps=1, max_ticks=self.s.eval_max_ticks)
            finally:
                env.transform.train()
        return laps

    def selection(self) -> dict | None:
        """``select_races`` deterministic races from the last grid slot (None when off; each lap within
        ``eval_max_ticks``), on their own TORCS on the port after the run's (``env.port + 1``; after the Ray
        workers' under ``collector=ray``)."""
        s = self.s
        if not s.select_races:
            return None
        workers = s.collector.num_workers if s.collector.schedule == "ray" else 0
        config = replace(s.env, port=s.env.port + 1 + workers)
        if self.track is None and s.transforms.preview:
            self.track, _ = track_model(s.env.race, config.port, s.track_cache)
        out = self.run_dir / "selection" / str(self.counters["env_steps"])
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return selection_races(self.policy, config, s.transforms, out, s.select_races, s.select_noise,
                                   s.eval_max_ticks, track=self.track)  # fmt: skip

    # -- checkpoints -----------------------------------------------------------

    def checkpoint(self) -> Path:
        """Write ``checkpoint/`` atomically (:func:`racer.training.checkpoint.save_checkpoint`); returns it."""
        return save_checkpoint(self.run_dir, self.loss, self.optimisers, self.counters, self.buffer, self.best_lap,
                               extra={"best_selection": self.best_selection, "last_eval": self.last_eval,
                                      "grids": [env.base_env.grid_rng_state() for env in self.envs]})  # fmt: skip

    def restore(self) -> None:
        """Load ``checkpoint/``: networks, optimisers, counters, random states and the buffer."""
        state = load_checkpoint(self.run_dir, self.loss, self.optimisers, self.counters)
        self.best_lap = state.get("best_lap")
        self.best_selection = state.get("best_selection")
        self.last_eval = state.get("last_eval")
        grids = state.get("grids", [])  # each track's lanes' (checkpoints of older runs: none, or one track's lanes)
        for env, lanes in zip(self.envs, [grids] if grids and isinstance(grids[0], dict) else grids):
            env.base_env.set_grid_rng_state(lanes)
        # the checkpoint's copy of the buffer is authoritative: drop the scratch storage of the killed run
        shutil.rmtree(self.run_dir / "replay", ignore_errors=True)
        self.buffer = load_replay(self.run_dir, self._new_buffer())
        self.logger.truncate(self.counters["env_steps"])  # rows the killed run logged after its checkpoint
