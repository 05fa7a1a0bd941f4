"""The driving task as a Gymnasium env, registered as ``racer/TorcsDrive-v0``: real TORCS under the same
transform stack as every racer path, for Stable-Baselines3, CleanRL and other Gymnasium code.

    import gymnasium as gym, racer.envs                                          # registers the id
    env = gym.make("racer/TorcsDrive-v0", port=3001)                          # Table 1, stage 1, seed 004's aids
    env = gym.make("racer/TorcsDrive-v0", race={"track": "e-track-3"}, transforms={"stage": 2})
    envs = racer.task.make_drive_vec(4, port=3001)                              # 4 TORCS, ports 3001..3004

- observation: ``Box(obs_size,)`` float32, Table 1's vector (32 values, 68 with ``stage=2``, plus the
  opponents' motion and any preview), bounded per value by :meth:`racer.transforms.observation.ObservationLayout.bounds`;
- action: ``Box(-1, 1, (2,))`` float32, (steer, accel-brake) through the one :class:`racer.transforms.AidsConfig`
  (``(1,)``, the steer alone, under ``constant_speed``);
- reward, ``terminated`` and ``truncated``: racer's (``reward="time_trial"`` or ``"race"``, the
  :class:`racer.envs.termination.TerminationConfig` predicates);
- ``info``: :class:`racer.envs.gym_adapter.EpisodeInfo`'s: ``end_reason`` (the predicate's name, ``"NONE"``
  mid-episode), ``stale_ticks`` (ticks TORCS simulated on a stale command at this step), ``lap_time`` (s of a
  lap completed at this step, else 0), ``distance`` (m raced since the start), ``laps``, ``best_lap_time`` (s,
  0 before a lap) and ``episode_stale_ticks`` of the episode so far.

Keyword arguments: ``race`` (a :class:`racer.envs.RaceConfig` or a dict of its fields), ``transforms`` (a
:class:`racer.transforms.TransformsConfig` or a dict, ``aids`` a dict of :class:`AidsConfig` fields),
``track_cache`` (where a preview's track model is cached) and any :class:`racer.envs.TorcsEnvConfig` field
(``port``, ``timeout_us``, ``reward``, ``termination`` as a dict, ...). The stack runs in training mode
(previous-steer noise on, as racer trains); ``transforms={"steer_noise": 0}`` turns it off. ``reset(seed=s)``
seeds the env (a random grid's draws) and torch's generator (the noise).
"""

from __future__ import annotations

from dataclasses import fields
from functools import partial

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from racer.envs.gym_adapter import DRIVE_ID, EpisodeInfo, register
from racer.envs.step import advance
from racer.envs.termination import TerminationConfig
from racer.envs.torcs.race_file import RaceConfig
from racer.envs.torcs_lane import TorcsEnvConfig
from racer.keys import ACTION, NEXT, OBSERVATION
from racer.task.env import make_env
from racer.transforms import AidsConfig, TransformsConfig


class TorcsDriveEnv(gym.Env):
    """Gymnasium env of the driving task over real TORCS (module docstring: spaces, info, keyword arguments)."""

    metadata = {"render_modes": []}

    def __init__(self, race: RaceConfig | dict | None = None, transforms=None, track_cache: str | None = None,
                 **env) -> None:  # fmt: skip
        race = RaceConfig(**race) if isinstance(race, dict) else (race or RaceConfig())
        if race.racers != 1:
            raise ValueError(f"race.racers={race.racers}: a Gymnasium env drives one car; use racer.envs.TorcsEnv "
                             "for several racer cars in one race")  # fmt: skip
        if isinstance(transforms, dict):
            given = dict(transforms)
            aids = given.pop("aids", None)
            transforms = TransformsConfig(aids=AidsConfig(**aids) if isinstance(aids, dict) else aids or AidsConfig(),
                                          **given)  # fmt: skip
        self.transforms = transforms or TransformsConfig()
        known = {f.name for f in fields(TorcsEnvConfig)} - {"race"}
        unknown = sorted(set(env) - known)
        if unknown:
            raise TypeError(f"{DRIVE_ID}: unknown keyword(s) {unknown}; give race=, transforms=, track_cache= or "
                            f"TorcsEnvConfig's fields {sorted(known)}")  # fmt: skip
        if isinstance(env.get("termination"), dict):
            env["termination"] = TerminationConfig(**env["termination"])
        self.config = TorcsEnvConfig(race=race, **env)
        self.env = make_env(self.config, self.transforms, track_cache=track_cache)
        self.env.transform.train()  # previous-steer noise on, as racer trains
        low, high = self.transforms.observation.bounds()
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.transforms.action_size,), dtype=np.float32)
        self._td = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
            torch.manual_seed(seed)
        self._td = self.env.reset()
        self.episode = EpisodeInfo()
        return self._obs(self._td), self.episode.info(self._td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError(f"{DRIVE_ID}: call reset() before step()")
        act = np.asarray(action, dtype=np.float32)
        if act.shape != self.action_space.shape:
            raise ValueError(f"action of shape {act.shape}: {DRIVE_ID} takes {self.action_space.shape} values "
                             "(steer, accel-brake) in [-1, 1]")  # fmt: skip
        if not np.isfinite(act).all():
            raise ValueError(f"action {act.tolist()} is not finite: the policy produced NaN or inf; check its "
                             "inputs and learning rate")  # fmt: skip
        td = self.env.step(self._td.set(ACTION, torch.from_numpy(act.clip(-1.0, 1.0))))
        out = td[NEXT]
        self.episode.add(out)
        terminated, truncated = bool(out["terminated"]), bool(out["truncated"])
        info = self.episode.info(out)
        self._td = None if (terminated or truncated) else advance(td)
        return self._obs(out), float(out["reward"]), terminated, truncated, info

    def close(self) -> None:
        self.env.close()

    @staticmethod
    def _obs(td) -> np.ndarray:
        return td[OBSERVATION].numpy().astype(np.float32, copy=True)


def make_drive_vec(num_envs: int, port: int = 3001, **kwargs) -> gym.vector.AsyncVectorEnv:
    """``num_envs`` :class:`TorcsDriveEnv` in Gymnasium's ``AsyncVectorEnv``, each in its own process with its own
    TORCS on ports ``port .. port + num_envs - 1``; ``kwargs`` as for one env."""
    if num_envs < 1:
        raise ValueError(f"num_envs={num_envs}: give at least one env")
    return gym.vector.AsyncVectorEnv([partial(_make_drive, port + i, kwargs) for i in range(num_envs)])


def _make_drive(port: int, kwargs: dict) -> gym.Env:
    """One sub-env, made in its worker process (registering the env there first)."""
    register()
    return gym.make(DRIVE_ID, port=port, **kwargs)
