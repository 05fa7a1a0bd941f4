"""The driving task, above the env, the transforms and the warm-up: what every path that drives the car builds.

    from racer.task import make_env
    env = make_env(TorcsEnvConfig(port=3001), TransformsConfig())      # TorcsEnv under the transform stack
    env = gymnasium.make("racer/TorcsDrive-v0", port=3001)             # the same, as a Gymnasium env

- :mod:`racer.task.env`: :func:`make_env`;
- :mod:`racer.task.gym`: :class:`TorcsDriveEnv` (``racer/TorcsDrive-v0``, registered by ``import racer.envs``)
  and :func:`make_drive_vec`.
"""

from racer.task.env import make_env
from racer.task.gym import TorcsDriveEnv, make_drive_vec

__all__ = ["TorcsDriveEnv", "make_drive_vec", "make_env"]
