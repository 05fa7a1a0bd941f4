"""Environments: :class:`TorcsEnv` over real TORCS, its configuration, and the raw SCR adapter as a Gymnasium env
(``racer/Torcs-v0``); importing it also registers the driving task's Gymnasium env (``racer/TorcsDrive-v0``,
:mod:`racer.task.gym`, loaded when made).

    from racer.envs import TorcsEnv
    env = TorcsEnv(port=3001)            # TORCS starts at the first reset
    td = env.rollout(100, policy)        # policy writes ("command", ...) keys
    env.close()
"""

from racer.envs.gym_adapter import DRIVE_ID, ENV_ID, TorcsGymEnv, register
from racer.envs.termination import EndReason, TerminationConfig
from racer.envs.torcs.instance import LEAGUE_TIMEOUT_US, SYNC
from racer.envs.torcs.race_file import Opponent, RaceConfig
from racer.envs.torcs_env import TorcsEnv, TorcsEnvConfig

register()

__all__ = [
    "DRIVE_ID", "ENV_ID", "EndReason", "LEAGUE_TIMEOUT_US", "Opponent", "RaceConfig", "SYNC",
    "TerminationConfig", "TorcsEnv", "TorcsEnvConfig", "TorcsGymEnv",
]  # fmt: skip
