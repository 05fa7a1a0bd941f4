"""A trained SAC, residual SAC or PPO run as a deterministic policy (``python -m racer.evaluate policy=run run=DIR``).

A run folder holds ``config.yaml`` (the run's configuration as resolved by
``racer.train``, the base's path included), ``checkpoint/state.pt`` (the last weights) and,
once an evaluation lapped, ``best_policy.pt`` (the fastest evaluation's
weights); :mod:`racer.training.checkpoint` reads both. The policy is the actor
with the chosen weights, acting on its mean (``ExplorationType.DETERMINISTIC``):
for residual SAC, base + delta * tanh(mean); for PPO its distribution's
``deterministic_sample`` on the observation normalised by the statistics saved
with the weights, and for the steering task (``transforms.constant_speed``)
the pedals of :class:`racer.transforms.steer_task.ConstantSpeed` beside it, so
the policy drives the 2-dim stack every evaluation builds.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from racer.training.builders import build_actor_and_loss, build_ppo
from racer.training.checkpoint import BEST_POLICY, CHECKPOINT, STATE, load_best_policy, load_networks
from racer.training.on_policy import PPOPolicy
from racer.losses.config import ON_POLICY
from racer.training.config import RunSettings
from racer.training.resolve import resolve
from racer.training.resume import load_train_config
from racer.transforms.steer_task import ConstantSpeed

WEIGHTS = ("last", "best")


class RunPolicy:
    """``td -> td`` with ``"action"``: the run's actor with its ``weights`` (last or best), deterministic, no gradients.

    ``aids`` and ``observation`` (the layout of what it reads) are the run's own (the transform stack it trained
    through); a camera policy's ``camera`` (the frames it reads, ``env.camera``), ``image_frames`` and
    ``image_pool`` too (None, 1 and 1 for the others), and ``action_repeat``, the ticks each of its commands is
    held (the run's ``env.action_repeat``: an evaluation holds them with ``transforms.hold_ticks``).
    """

    def __init__(self, run_dir: Path, weights: str = "last") -> None:
        if weights not in WEIGHTS:
            raise ValueError(f"run_weights={weights!r}: choose one of {WEIGHTS}")
        run_dir = Path(run_dir)
        config, state = run_dir / "config.yaml", run_dir / CHECKPOINT / STATE
        if weights == "best":
            state = run_dir / BEST_POLICY
        for path in (config, state):
            if not path.is_file():
                raise FileNotFoundError(f"run={run_dir}: {path.name} is missing; give the folder of a racer.train "
                                        "sac, residual_sac or ppo run that wrote a checkpoint (run_weights=best: one "
                                        "whose evaluations completed a lap)")  # fmt: skip
        self.settings: RunSettings = resolve(load_train_config(config))
        ppo = self.settings.loss.name in ON_POLICY
        self.actor, loss = (build_ppo if ppo else build_actor_and_loss)(self.settings)[:2]
        if weights == "best":
            params, saved = load_best_policy(run_dir, with_extra=True)
        else:
            saved = load_networks(run_dir, loss)
            params = loss.actor_network_params
        params.to_module(self.actor)  # once: swapping weights in per call costs milliseconds
        self.policy = self.actor
        if ppo:  # its observation statistics, and the pedals of the steering task
            speed = self.settings.transforms.constant_speed
            self.policy = PPOPolicy(self.actor, saved.get("obs_norm"), ConstantSpeed(speed) if speed is not None else None)
        self.aids = self.settings.transforms.aids
        self.observation = self.settings.transforms.observation
        self.camera = self.settings.env.camera if self.settings.transforms.image else None
        self.image_frames = self.settings.transforms.image_frames
        self.image_pool = self.settings.transforms.image_pool
        self.action_repeat = self.settings.env.action_repeat

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.policy(td)
