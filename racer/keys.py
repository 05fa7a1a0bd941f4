"""TensorDict key names used across racer, in one place so a rename is one edit.

Raw SCR fields live under ``(SCR, name)``, the SCR command under
``(COMMAND, name)``; names are the protocol's (``protocol.SENSOR_FIELDS``,
``COMMAND_FIELDS`` in ``racer.envs.torcs_env``). Every key that crosses a
module is here; TorchRL's own (``"next"``, ``"done"``, ...) too, so code reads
the constants, not literals.
"""

SCR = "scr"
CAMERA = "camera"  # a rendering instance's frames: (CAMERA, RGB) uint8 [H, W, 3], (CAMERA, DEPTH) float32 [H, W, 1]
RGB = "rgb"
DEPTH = "depth"
IMAGE = "image"  # a camera policy's input: float32 [C, H, W] in [0, 1] (transforms.image; C = 3 x image_frames)
FEATURES = "features"  # a camera PPO actor's CNN features, float32 [512] (model.share_cnn: its value head reads them)
ACTION = "action"  # the policy's (steer, accel-brake) in [-1, 1]^2
OBSERVATION = "observation"  # the policy's input vector (seed 004, Table 1)
COMMAND = "command"
END_REASON = "end_reason"
STALE_TICKS = "stale_ticks"
CONTACT = "contact"  # 1 when a contact with another car began at the step
LAP_TIME = "lap_time"
TRACK_LENGTH = "track_length"  # m, the loaded track's centre-line length (from TORCS)
SENT = "sent"  # the command a step sent, after clamping: (accel, brake, steer, clutch, gear)
REWARD_TERMS = "reward_terms"  # the step's reward terms, racer.envs.reward.TERMS order
EPISODE = "episode"
REWARD = "reward"
NEXT = "next"
DONE = "done"
TERMINATED = "terminated"
LEARNER_ACTION = "learner_action"  # distillation: the student's own action at a visited state
EXPERT_ACTION = "expert_action"  # race telemetry: an expert's action on the state a policy acted on (not executed)
EXPERT_PASS = "expert_pass"  # race telemetry: the side of an expert's pass under way there (+1 left, -1 right, 0 none)
POLICY_PASS = "policy_pass"  # race telemetry: a branched student's own pass decision (+1 left, -1 right, 0 none)
DEMO_OBSERVATION = "demo_observation"  # residual SAC: observations sampled from the demonstrations (Eq. 6)
BASE_ACTION = "base_action"  # residual SAC: the frozen base's action
