"""A Gymnasium view of :class:`racer.envs.TorcsEnv`, registered as ``racer/Torcs-v0``.

    import gymnasium as gym, racer.envs
    env = gym.make("racer/Torcs-v0", port=3001)

Observations are a ``Dict`` of float32 boxes, one per SCR field, shaped and
bounded as ``protocol.SENSORS`` gives them (infinite where the server sets no
bound); the action is a ``Dict`` with ``accel``, ``brake``,
``clutch`` (Box [0, 1]), ``steer`` (Box [-1, 1]) and ``gear`` (Discrete, -1..7).
``info`` carries ``end_reason``, ``lap_time`` and ``stale_ticks`` of the step, and
the episode's ``laps``, ``best_lap_time`` and ``episode_stale_ticks`` so far; at the episode's end also
``ignored_datagrams`` (datagrams the robot ignored because a stranger sent them).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from racer.envs.termination import EndReason
from racer import protocol
from racer.envs.torcs_env import TorcsEnv, TorcsEnvConfig
from racer.keys import END_REASON, LAP_TIME, SCR, STALE_TICKS

ENV_ID = "racer/Torcs-v0"
DRIVE_ID = "racer/TorcsDrive-v0"  # the driving task (racer.task.gym), registered here with the raw env


class EpisodeInfo:
    """A Gymnasium env's ``info`` for the steps of one episode: the step's ``end_reason`` (name), ``lap_time`` (s of
    a lap completed at the step, else 0), ``stale_ticks`` and ``distance`` (m, SCR's distRaced: raced since the
    start), and the episode's ``laps``, ``best_lap_time`` (s, 0 before a lap) and ``episode_stale_ticks`` so far.
    Reads the env's step output (its ``"next"``)."""

    def __init__(self) -> None:
        self.laps, self.best_lap, self.stale = 0, 0.0, 0

    def add(self, td) -> None:
        """Count one step's lap and stale ticks."""
        lap = float(td[LAP_TIME])
        if lap > 0:
            self.laps += 1
            self.best_lap = lap if self.best_lap == 0 else min(lap, self.best_lap)
        self.stale += int(td[STALE_TICKS])

    def info(self, td) -> dict:
        return {
            END_REASON: EndReason(int(td[END_REASON])).name,
            LAP_TIME: float(td[LAP_TIME]),
            STALE_TICKS: int(td[STALE_TICKS]),
            "distance": float(td[SCR, "distRaced"]),
            "laps": self.laps,
            "best_lap_time": self.best_lap,
            "episode_stale_ticks": self.stale,
        }


class TorcsGymEnv(gym.Env):
    """Gymnasium environment over real TORCS; keyword arguments as for :class:`TorcsEnv`."""

    metadata = {"render_modes": []}

    def __init__(self, config: TorcsEnvConfig | None = None, **overrides) -> None:
        self.env = TorcsEnv(config, **overrides)
        self.observation_space = spaces.Dict(
            {name: spaces.Box(f.low, f.high, shape=(f.count,), dtype=np.float32) for name, f in protocol.SENSORS.items()}
        )
        unit = dict(shape=(1,), dtype=np.float32)
        self.action_space = spaces.Dict(
            accel=spaces.Box(0.0, 1.0, **unit),
            brake=spaces.Box(0.0, 1.0, **unit),
            steer=spaces.Box(-1.0, 1.0, **unit),
            clutch=spaces.Box(0.0, 1.0, **unit),
            gear=spaces.Discrete(9, start=-1),
        )

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        td = self.env.reset()
        self.episode = EpisodeInfo()
        return self._obs(td), self.episode.info(td)

    def step(self, action):
        command = {k: torch.as_tensor(np.asarray(v, dtype=np.float32).reshape(1)) for k, v in action.items() if k != "gear"}
        command["gear"] = torch.tensor([int(action.get("gear", 1))])
        td = self.env.step(TensorDict(command=TensorDict(command, batch_size=[]), batch_size=[]))["next"]
        self.episode.add(td)
        return (
            self._obs(td),
            float(td["reward"]),
            bool(td["terminated"]),
            bool(td["truncated"]),
            self._final_info(td),
        )

    def close(self) -> None:
        self.env.close()

    @staticmethod
    def _obs(td) -> dict[str, np.ndarray]:
        return {name: td[SCR, name].numpy() for name in protocol.SENSOR_FIELDS}

    def _final_info(self, td) -> dict:
        """The step's :class:`EpisodeInfo` plus, at an episode's end, ``ignored_datagrams``: what the robot ignored
        from strangers."""
        info = self.episode.info(td)
        if bool(td["done"]):
            info["ignored_datagrams"] = self.env.ignored_datagrams
        return info


def register() -> None:
    """Register :data:`ENV_ID` and :data:`DRIVE_ID` (:class:`racer.task.gym.TorcsDriveEnv`, loaded when made)
    with Gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="racer.envs.gym_adapter:TorcsGymEnv")
    if DRIVE_ID not in gym.registry:
        gym.register(DRIVE_ID, entry_point="racer.task.gym:TorcsDriveEnv")
