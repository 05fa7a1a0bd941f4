"""A trained SAC or residual SAC run as a deterministic policy (``python -m racer.evaluate policy=run run=DIR``).

A run folder holds ``config.yaml`` (the run's configuration as resolved by
``racer.train``, the base's path included) and ``checkpoint/state.pt``. The
policy is the actor with the checkpoint's weights, acting on its mean
(``ExplorationType.DETERMINISTIC``): for residual SAC, base + delta * tanh(mean).
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from racer.training.config import RunSettings, settings_from
from racer.training.off_policy import build_actor_and_loss


class RunPolicy:
    """``td -> td`` with ``"action"``: the run's actor at its last checkpoint, deterministic, no gradients."""

    def __init__(self, run_dir: Path) -> None:
        run_dir = Path(run_dir)
        config, state = run_dir / "config.yaml", run_dir / "checkpoint" / "state.pt"
        for path in (config, state):
            if not path.is_file():
                raise FileNotFoundError(f"run={run_dir}: {path.name} is missing; give the folder of a racer.train "
                                        "sac or residual_sac run that wrote a checkpoint")  # fmt: skip
        self.settings: RunSettings = settings_from(OmegaConf.load(config))
        self.actor, loss = build_actor_and_loss(self.settings)
        loss.load_state_dict(torch.load(state, weights_only=True)["loss"])
        self.params = loss.actor_network_params

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC), self.params.to_module(self.actor):
            return self.actor(td)
