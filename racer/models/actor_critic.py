"""SAC actor and critic builders of seed 004 (Table 4): 256-256-128 trunks with LayerNorm.

Keys: the actor reads ``"observation"`` (``batch + (obs_dim,)``) and writes
``"loc"``, ``"scale"`` and ``"action"`` (``batch + (2,)``, in [-1, 1], TanhNormal);
the critic reads ``"observation"`` and ``"action"`` and writes
``"state_action_value"`` (``batch + (1,)``).

The actor's mean and log-std come from two separate heads on a shared trunk,
so a loss on the mean alone (the residual anchor of Eq. 6) leaves the log-std
head untouched.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator

from racer.keys import ACTION, OBSERVATION
from racer.models.layers import HIDDEN, mlp, trunk

ACTION_DIM = 2
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class GaussianHeads(nn.Module):
    """Trunk (LayerNorm MLP) -> (loc, scale) from two linear heads; scale = exp(clamped log-std)."""

    def __init__(self, obs_dim: int, act_dim: int = ACTION_DIM, hidden: tuple[int, ...] = HIDDEN) -> None:
        super().__init__()
        self.hidden = tuple(hidden)
        self.trunk = trunk(obs_dim, hidden)
        self.loc = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(observation)
        return self.loc(h), self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX).exp()


def action_spec(act_dim: int = ACTION_DIM) -> Bounded:
    return Bounded(-1.0, 1.0, shape=(act_dim,))


def make_actor(obs_dim: int = 32, hidden: tuple[int, ...] = HIDDEN) -> ProbabilisticActor:
    """The SAC actor: ``"observation"`` -> TanhNormal over [-1, 1]^2 -> ``"action"``."""
    heads = TensorDictModule(GaussianHeads(obs_dim, ACTION_DIM, hidden), in_keys=[OBSERVATION], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        heads,
        in_keys=["loc", "scale"],
        spec=action_spec(),
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=False,
    )


class _QNet(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.net = mlp(obs_dim + act_dim, 1, hidden)

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([observation, action], dim=-1))


def make_critic(obs_dim: int = 32, hidden: tuple[int, ...] = HIDDEN) -> ValueOperator:
    """One Q network ``(observation, action) -> state_action_value``; SACLoss makes the twin."""
    return ValueOperator(_QNet(obs_dim, ACTION_DIM, hidden), in_keys=[OBSERVATION, ACTION])


def frozen(module: TensorDictModule) -> TensorDictModule:
    """``module`` with every parameter's gradient switched off (the residual policy's base)."""
    for p in module.parameters():
        p.requires_grad_(False)
    return module.eval()


__all__ = ["GaussianHeads", "action_spec", "frozen", "make_actor", "make_critic"]
