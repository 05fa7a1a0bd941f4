"""The ``model`` node: the networks' shape (:mod:`racer.models.actor_critic`, :mod:`racer.models.ppo`)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ModelConfig:
    """Actor and critics: hidden layer widths, LayerNorm after every hidden layer (seed 004, Table 4);
    ``distribution``: ppo's action head (:data:`racer.models.ppo.DISTRIBUTIONS`: normal, tanh_normal,
    truncated_normal, beta)."""

    hidden: tuple[int, ...] = (256, 256, 128)
    distribution: str = "beta"
