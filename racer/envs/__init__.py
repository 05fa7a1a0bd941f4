"""Environments: :class:`TorcsEnv` over real TORCS, its configuration, and two Gymnasium envs: the driving task
(``racer/TorcsDrive-v0``, :mod:`racer.envs.gym_drive`) and the raw SCR adapter (``racer/Torcs-v0``).

    from racer.envs import TorcsEnv
    env = TorcsEnv(port=3001)            # TORCS starts at the first reset
    td = env.rollout(100, policy)        # policy writes ("command", ...) keys
    env.close()
"""

from racer.envs.gym_adapter import ENV_ID, TorcsGymEnv, register
from racer.envs.gym_drive import DRIVE_ID, TorcsDriveEnv, make_drive_vec, register_drive
from racer.envs.termination import EndReason, TerminationConfig
from racer.envs.torcs.instance import LEAGUE_TIMEOUT_US, SYNC
from racer.envs.torcs.race_file import Opponent, RaceConfig
from racer.envs.torcs_env import TorcsEnv, TorcsEnvConfig

register()
register_drive()

__all__ = [
    "DRIVE_ID", "ENV_ID", "EndReason", "LEAGUE_TIMEOUT_US", "Opponent", "RaceConfig", "SYNC",
    "TerminationConfig", "TorcsDriveEnv", "TorcsEnv", "TorcsEnvConfig", "TorcsGymEnv", "make_drive_vec",
]  # fmt: skip
