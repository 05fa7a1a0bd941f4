"""Schedules of the losses' coefficients."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LinearDecay:
    """start at step 0, decaying linearly to end at ``steps``, constant after (seed 004: 100 -> 0 over 300k-500k)."""

    start: float = 100.0
    end: float = 0.0
    steps: int = 400_000

    def __post_init__(self) -> None:
        if self.steps <= 0:
            raise ValueError(f"steps={self.steps}: the decay needs a positive span of environment steps")

    def __call__(self, step: int) -> float:
        frac = min(max(step, 0) / self.steps, 1.0)
        return self.start + (self.end - self.start) * frac
