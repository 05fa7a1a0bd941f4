"""TensorDict transforms for TorcsEnv (TorchRL ``Transform`` subclasses).

- :class:`DrivingAids` with :class:`AidsConfig`: the policy's 2-dim action to the SCR command.
- :class:`ObservationVector`: seed 004's 32/68-dim observation from raw fields; :class:`ObservationLayout`: what a
  network's observation holds (stage, preview, lap clock, opponents' encoding and motion), value by value.
- :class:`OpponentMotion`: the opponent sectors' closing speeds, appended to a stage-2 observation (optional).
- :class:`TrackPreview`: the track model's curvature ahead, appended to the observation (optional).
- :class:`PrevSteerNoise`: anti-copycat noise on index 31, training mode only.
- :class:`EpisodeStats`: laps, best lap, stale ticks, return per episode.
- :func:`build_transforms` with :class:`TransformsConfig`: the whole stack (:func:`racer.task.make_env`: TorcsEnv under it).
"""

from racer.transforms.aids import AidsConfig, DrivingAids, apply_aids
from racer.transforms.episode_stats import EpisodeStats
from racer.transforms.observation import ObservationLayout, ObservationVector, observation_vector
from racer.transforms.opponent_motion import OpponentMotion
from racer.transforms.preview import TrackPreview
from racer.transforms.stack import TransformsConfig, build_transforms
from racer.transforms.steer_noise import PrevSteerNoise, perturb_prev_steer

__all__ = [
    "AidsConfig", "DrivingAids", "EpisodeStats", "ObservationLayout", "ObservationVector", "OpponentMotion",
    "PrevSteerNoise", "TrackPreview", "TransformsConfig", "apply_aids", "build_transforms",
    "observation_vector", "perturb_prev_steer",
]  # fmt: skip
