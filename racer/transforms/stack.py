"""The transform stack between a policy and ``TorcsEnv``, built from one configuration.

    env = TransformedEnv(TorcsEnv(port=3001), build_transforms(TransformsConfig()))

Order: DrivingAids (action -> command, applied on the way in), then on the way
out ObservationVector, PrevSteerNoise (training mode only), optional VecNorm on
the observation, optional reward scaling and clipping, and EpisodeStats.
Every path that drives the car (collection, training, evaluation, scoring)
builds its stack here from the same :class:`AidsConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from torchrl.envs.transforms import Compose, RewardClipping, RewardScaling, VecNormV2

from racer.transforms.aids import AidsConfig, DrivingAids
from racer.transforms.episode_stats import EpisodeStats
from racer.transforms.observation import OBSERVATION, ObservationVector
from racer.transforms.steer_noise import PrevSteerNoise


@dataclass
class TransformsConfig:
    """Settings of the stack; Hydra's ``transforms`` group maps onto it.

    Attributes:
        aids: the driving aids (one object for every path).
        stage: observation stage, 1 (32 values) or 2 (68).
        steer_noise: sigma of the previous-steer noise in training mode; 0 disables.
        vecnorm: normalise the observation with running statistics (TorchRL VecNormV2).
        vecnorm_decay: the running statistics' decay.
        reward_scale: multiply rewards by this (1 = off).
        reward_clip: clip rewards to [-reward_clip, reward_clip] after scaling (None = off).
    """

    aids: AidsConfig = field(default_factory=AidsConfig)
    stage: int = 1
    steer_noise: float = 0.15
    vecnorm: bool = False
    vecnorm_decay: float = 0.9999
    reward_scale: float = 1.0
    reward_clip: float | None = None

    def __post_init__(self) -> None:
        if self.reward_clip is not None and self.reward_clip <= 0:
            raise ValueError(f"reward_clip={self.reward_clip}: give a positive bound or None to switch clipping off")
        if self.reward_scale <= 0:
            raise ValueError(f"reward_scale={self.reward_scale} must be positive")


def build_transforms(cfg: TransformsConfig | None = None) -> Compose:
    """The Compose of the stack for ``cfg`` (defaults: seed 004's aids, stage 1, noise 0.15)."""
    cfg = cfg or TransformsConfig()
    parts = [
        DrivingAids(cfg.aids),
        ObservationVector(cfg.stage),
        PrevSteerNoise(cfg.steer_noise),
    ]
    if cfg.vecnorm:
        parts.append(VecNormV2(in_keys=[OBSERVATION], decay=cfg.vecnorm_decay))
    if cfg.reward_scale != 1.0:
        parts.append(RewardScaling(loc=0.0, scale=cfg.reward_scale))
    if cfg.reward_clip is not None:
        parts.append(RewardClipping(-cfg.reward_clip, cfg.reward_clip))
    parts.append(EpisodeStats())
    return Compose(*parts)
