"""TensorDict transforms for TorcsEnv (TorchRL ``Transform`` subclasses)."""

from racer.transforms.episode_stats import EpisodeStats

__all__ = ["EpisodeStats"]
