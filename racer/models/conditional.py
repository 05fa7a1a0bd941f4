"""Conditional imitation networks (seeds 001 and 002): the high-level command decides what the network does.

Each reads an observation whose last ``commands`` values are the command's one-hot
(:class:`racer.transforms.command.CommandTransform`, ``transforms.commands=true``) and returns the action's two
values before tanh (:class:`racer.models.Student` applies it), ``batch + (2,)``; :meth:`ConditionalNet.speed`
predicts the car's speed (the observation's ``speedX``, Table 1's index 19: km/h / 300) from the trunk's
features, seed 001's speed-prediction branch, trained through ``loss.speed_weight``. In a vector observation
the speed is also an input, so the branch regularises the trunk rather than recovering a hidden quantity.

``branched`` (seed 001, CILRS): a shared trunk on the observation without the command, one head per command;
    the command selects the head, so only the selected head's weights get a state's gradient.
``early`` (seed 002): the command joins the inputs; one network on all of them.
``late`` (seed 002): a trunk on the observation without the command; the command joins its features before
    the head.

Hidden layers are :func:`racer.models.layers.mlp`'s (Linear, LayerNorm, ReLU); ``hidden`` gives the trunk's
widths, and every head (the speed head too) has one hidden layer of ``hidden[-1]``.
"""

from __future__ import annotations

import torch
from torch import nn

from racer.models.layers import mlp, trunk

#: The conditional networks (``model=cil_NAME``).
CONDITIONALS = ("branched", "early", "late")
SPEED_INDEX = 19  # Table 1's speedX (km/h / 300)


def _head(in_dim: int, width: int, out_dim: int) -> nn.Sequential:
    return mlp(in_dim, out_dim, (width,))


class ConditionalNet(nn.Module):
    """One of :data:`CONDITIONALS` on ``obs_dim`` values, the last ``commands`` of them the command's one-hot.

    ``forward(observation)`` gives the action before tanh, ``batch + (2,)``; :meth:`speed` the predicted speed,
    ``batch``; :meth:`heads` a branched network's every head's action before tanh, ``batch + (commands, 2)``.
    """

    def __init__(self, kind: str, obs_dim: int, commands: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        if kind not in CONDITIONALS:
            raise ValueError(f"conditional network {kind!r}: choose one of {CONDITIONALS}")
        if not 2 <= commands < obs_dim:
            raise ValueError(f"a conditional network of {obs_dim} inputs with {commands} commands: the observation "
                             "must end with the command's one-hot (transforms.commands=true)")  # fmt: skip
        self.kind, self.commands, self.hidden = kind, int(commands), tuple(hidden)
        width = self.hidden[-1]
        state_dim = obs_dim - commands
        self.trunk = trunk(obs_dim if kind == "early" else state_dim, self.hidden)
        if kind == "branched":
            self.branches = nn.ModuleList(_head(width, width, 2) for _ in range(commands))
        else:
            self.head = _head(width + (commands if kind == "late" else 0), width, 2)
        self.speed_head = _head(width, width, 1)

    def _split(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return observation[..., : -self.commands], observation[..., -self.commands :]

    def features(self, observation: torch.Tensor) -> torch.Tensor:
        """The trunk's features, ``batch + (hidden[-1],)``: of the whole observation (early) or of the
        observation without the command (branched, late)."""
        state, _ = self._split(observation)
        return self.trunk(observation if self.kind == "early" else state)

    def heads(self, observation: torch.Tensor) -> torch.Tensor:
        """A branched network's action of every head (before tanh), ``batch + (commands, 2)``."""
        if self.kind != "branched":
            raise ValueError(f"a {self.kind} network has one head; heads() is for a branched one")
        f = self.features(observation)
        return torch.stack([branch(f) for branch in self.branches], dim=-2)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        _, command = self._split(observation)
        if self.kind == "branched":
            index = command.argmax(-1, keepdim=True).unsqueeze(-1).expand(*command.shape[:-1], 1, 2)
            return self.heads(observation).gather(-2, index).squeeze(-2)
        f = self.features(observation)
        return self.head(torch.cat([f, command], dim=-1) if self.kind == "late" else f)

    def speed(self, observation: torch.Tensor) -> torch.Tensor:
        """The predicted speed (km/h / 300, the observation's own scale of ``speedX``), ``batch``."""
        return self.speed_head(self.features(observation)).squeeze(-1)


__all__ = ["CONDITIONALS", "SPEED_INDEX", "ConditionalNet"]
