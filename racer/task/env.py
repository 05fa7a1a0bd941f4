"""The driving task: ``TorcsEnv`` under the transform stack, a preview's track model built first when needed.

    env = make_env(env_config, TransformsConfig(preview=[20, 50, 100]))   # the track's model first (cached)
"""

from __future__ import annotations

from pathlib import Path

from torchrl.envs.transforms import TransformedEnv

from racer.envs import TorcsEnv
from racer.transforms import TransformsConfig, build_transforms
from racer.warmup import track_model


def make_env(env_config, cfg: TransformsConfig | None = None, track_cache: str | Path | None = None, port: int | None = None,
             track=None, num_envs: int | None = None) -> TransformedEnv:
    """``TorcsEnv(env_config, num_envs=num_envs)`` under the stack of ``cfg``. With a preview, the race's track
    model comes from ``track`` or from :func:`racer.warmup.track_model` (cached in ``track_cache``, else a
    warm-up lap first on ``port``, default the env's)."""
    cfg = cfg or TransformsConfig()
    if cfg.preview and track is None:
        track, _ = track_model(env_config.race, env_config.port if port is None else port, track_cache)
    return TransformedEnv(TorcsEnv(env_config, num_envs=num_envs), build_transforms(cfg, track))
