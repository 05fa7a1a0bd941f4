"""DAgger's critical-state selection of DA-RB (seed 000): which learner-visited states to keep.

    S_c = { s : H(s, pi, pi*) > alpha * max_s H(s, pi, pi*) }

with the criterion H the absolute error of the learner's action against the
teacher's relabelled action, either on the brake alone (``"brake"``: the brake
the driving aids derive, max(0, -a_ab)) or on all controls (``"all"``: the sum
of absolute errors over steer and accel-brake). Actions are ``batch + (2,)``
in [-1, 1] (steer, accel-brake). The DAgger loop (drive, relabel, aggregate,
retrain) builds on this.
"""

from __future__ import annotations

import torch

CRITERIA = ("brake", "all")


def selection_criterion(learner: torch.Tensor, teacher: torch.Tensor, criterion: str = "brake") -> torch.Tensor:
    """H per state, shape ``batch``."""
    if criterion == "brake":
        return ((-learner[..., 1]).clamp(min=0) - (-teacher[..., 1]).clamp(min=0)).abs()
    if criterion == "all":
        return (learner - teacher).abs().sum(-1)
    raise ValueError(f"criterion={criterion!r}: choose one of {CRITERIA}")


def critical_states(
    learner: torch.Tensor, teacher: torch.Tensor, alpha: float = 0.5, criterion: str = "brake"
) -> torch.Tensor:
    """Boolean mask (shape ``batch``) of the states whose criterion exceeds ``alpha`` times its maximum."""
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"alpha={alpha}: DA-RB keeps states above alpha * max with 0 <= alpha < 1")
    h = selection_criterion(learner, teacher, criterion)
    top = h.max()
    if top <= 0:
        return torch.zeros_like(h, dtype=torch.bool)  # the learner agrees with the teacher everywhere
    return h > alpha * top
