"""Behavioural cloning with corner weighting (seed 004, Eq. 7) and previous-steer noise.

    L_BC = mean_i (1 + k |a_i^steer|) * || f(s_i) - a_i ||^2,   k = 4

Keys: ``"observation"`` (``batch + (obs_dim,)``) and the teacher's
``"action"`` (``batch + (2,)``). In training mode each batch's observations
pass through :func:`racer.transforms.perturb_prev_steer` first, the code the
environment's :class:`racer.transforms.PrevSteerNoise` uses, so the dataset and the environment cannot drift apart.
Output: ``"loss_bc"`` (scalar). :func:`corner_weighted_loss` is the math,
shared with :class:`racer.losses.DAggerLoss` (the same Eq. 7 on
expert-relabelled learner states).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from racer.keys import ACTION, OBSERVATION
from racer.transforms.steer_noise import perturb_prev_steer


def corner_weighted_loss(
    student: nn.Module,
    observation: torch.Tensor,
    target: torch.Tensor,
    corner_weight: float = 4.0,
    steer_noise: float = 0.0,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Eq. 7, the scalar mean_i (1 + k |a_i^steer|) * || f(s_i) - a_i ||^2.

    ``observation`` is ``batch + (obs_dim,)``, ``target`` (a) ``batch + (2,)``; ``steer_noise`` > 0
    perturbs the observations' previous steer first (callers pass 0 outside training). ``mask``
    (boolean, ``batch``) restricts the mean to the states it marks: the others contribute nothing, and
    with none marked the loss is 0 (still part of the graph).
    """
    if steer_noise > 0:
        observation = perturb_prev_steer(observation, steer_noise)
    weight = 1.0 + corner_weight * target[..., 0].abs()
    per_state = weight * (student(observation) - target).pow(2).sum(-1)
    if mask is None:
        return per_state.mean()
    return torch.where(mask, per_state, torch.zeros_like(per_state)).sum() / mask.sum().clamp(min=1)


class BCLoss(LossModule):
    """Corner-weighted regression of the teacher's action.

    Args:
        student: a module ``observation -> action`` (``racer.models.Student``).
        corner_weight: k of Eq. 7 (4).
        steer_noise: sigma of the previous-steer noise (0.15; 0 disables).
    """

    def __init__(self, student: nn.Module, corner_weight: float = 4.0, steer_noise: float = 0.15) -> None:
        super().__init__()
        self.student = student
        self.corner_weight = corner_weight
        self.steer_noise = steer_noise

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        noise = self.steer_noise if self.training else 0.0
        loss = corner_weighted_loss(
            self.student, tensordict.get(OBSERVATION), tensordict.get(ACTION), self.corner_weight, noise
        )
        return TensorDict({"loss_bc": loss}, batch_size=[])
