"""Environments: :class:`TorcsEnv` over real TORCS, its configuration, and the Gymnasium adapter.

    from racer.envs import TorcsEnv
    env = TorcsEnv(port=3001)            # TORCS starts at the first reset
    td = env.rollout(100, policy)        # policy writes ("command", ...) keys
    env.close()
"""

from racer.envs.gym_adapter import ENV_ID, TorcsGymEnv, register
from racer.envs.termination import EndReason, TerminationConfig
from racer.envs.torcs.instance import LEAGUE_TIMEOUT_US, SYNC
from racer.envs.torcs.race_file import Opponent, RaceConfig
from racer.envs.torcs_env import TorcsEnv, TorcsEnvConfig

register()

__all__ = [
    "ENV_ID", "EndReason", "LEAGUE_TIMEOUT_US", "Opponent", "RaceConfig", "SYNC",
    "TerminationConfig", "TorcsEnv", "TorcsEnvConfig", "TorcsGymEnv",
]  # fmt: skip
