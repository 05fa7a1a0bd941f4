"""A trained SAC or residual SAC run as a deterministic policy (``python -m racer.evaluate policy=run run=DIR``).

A run folder holds ``config.yaml`` (the run's configuration as resolved by
``racer.train``, the base's path included; Hydra's ``.hydra/config.yaml`` is
read when it is missing), ``checkpoint/state.pt`` (the last weights) and,
once an evaluation lapped, ``best_policy.pt`` (the fastest evaluation's
weights). The policy is the actor with the chosen weights, acting on its mean
(``ExplorationType.DETERMINISTIC``): for residual SAC, base + delta * tanh(mean).
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from racer.training.config import RunSettings, settings_from
from racer.training.off_policy import BEST_POLICY, build_actor_and_loss

WEIGHTS = ("last", "best")


class RunPolicy:
    """``td -> td`` with ``"action"``: the run's actor with its ``weights`` (last or best), deterministic, no gradients."""

    def __init__(self, run_dir: Path, weights: str = "last") -> None:
        if weights not in WEIGHTS:
            raise ValueError(f"run_weights={weights!r}: choose one of {WEIGHTS}")
        run_dir = Path(run_dir)
        config, state = run_dir / "config.yaml", run_dir / "checkpoint" / "state.pt"
        if not config.is_file() and (run_dir / ".hydra" / "config.yaml").is_file():
            config = run_dir / ".hydra" / "config.yaml"  # a run from before config.yaml (complete when base= was given)
        if weights == "best":
            state = run_dir / BEST_POLICY
        for path in (config, state):
            if not path.is_file():
                raise FileNotFoundError(f"run={run_dir}: {path.name} is missing; give the folder of a racer.train "
                                        "sac or residual_sac run that wrote a checkpoint (run_weights=best: one "
                                        "whose evaluations completed a lap)")  # fmt: skip
        self.settings: RunSettings = settings_from(OmegaConf.load(config))
        self.actor, loss = build_actor_and_loss(self.settings)
        saved = torch.load(state, weights_only=True)
        if weights == "best":
            params = TensorDict(saved["actor"], batch_size=[]).unflatten_keys(".")
        else:
            loss.load_state_dict(saved["loss"])
            params = loss.actor_network_params
        params.to_module(self.actor)  # once: swapping weights in per call costs milliseconds

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.actor(td)
