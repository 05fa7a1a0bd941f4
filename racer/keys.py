"""TensorDict key names used across racer, in one place so a rename is one edit.

Raw SCR fields live under ``(SCR, name)``, the SCR command under
``(COMMAND, name)``; names are the protocol's (``protocol.SENSOR_FIELDS``,
``COMMAND_FIELDS`` in ``racer.envs.torcs_env``).
"""

SCR = "scr"
COMMAND = "command"
END_REASON = "end_reason"
STALE_TICKS = "stale_ticks"
LAP_TIME = "lap_time"
EPISODE = "episode"
REWARD = "reward"
