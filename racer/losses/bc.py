"""Behavioural cloning with corner weighting (seed 004, Eq. 7) and previous-steer noise.

    L_BC = mean_i (1 + k |a_i^steer|) * || f(s_i) - a_i ||^2,   k = 4

Keys: ``"observation"`` (``batch + (obs_dim,)``) and the teacher's
``"action"`` (``batch + (2,)``). In training mode each batch's observations
pass through :func:`racer.transforms.perturb_prev_steer` first, the code the
environment's :class:`racer.transforms.PrevSteerNoise` uses, so the dataset and the environment cannot drift apart.
Output: ``"loss_bc"`` (scalar).
"""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from racer.transforms.steer_noise import perturb_prev_steer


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
        obs = tensordict.get("observation")
        target = tensordict.get("action")
        if self.training and self.steer_noise > 0:
            obs = perturb_prev_steer(obs, self.steer_noise)
        weight = 1.0 + self.corner_weight * target[..., 0].abs()
        err = (self.student(obs) - target).pow(2).sum(-1)
        return TensorDict({"loss_bc": (weight * err).mean()}, batch_size=[])
