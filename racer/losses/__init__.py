"""Loss modules, importable in a notebook::

    from racer.losses import SACLoss, ResidualSACLoss, BCLoss, DAggerLoss, critical_states

- :class:`SACLoss`: TorchRL's SACLoss with seed 004's defaults (twin Q, auto entropy -dim(A), gamma 0.99).
- :class:`ResidualSACLoss`: Eq. 6, the lambda-scaled actor term plus the mean-only anchor on demonstrations.
- :class:`BCLoss`: Eq. 7, corner-weighted regression with previous-steer noise.
- :class:`DAggerLoss`: Eq. 7 on expert-relabelled learner states, optionally on DA-RB's critical states only.
- :func:`critical_states`: DA-RB's selection rule (seed 000).
"""

from racer.losses.bc import BCLoss
from racer.losses.dagger import DAggerLoss, critical_states, selection_criterion
from racer.losses.residual_sac import ResidualSACLoss
from racer.losses.sac import SACLoss, soft_update
from racer.losses.schedules import LinearDecay

__all__ = [
    "BCLoss", "DAggerLoss", "LinearDecay", "ResidualSACLoss", "SACLoss", "critical_states", "selection_criterion",
    "soft_update",
]  # fmt: skip
