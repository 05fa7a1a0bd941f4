# @package _global_
# PPO on the full task (steer, accel-brake): +exp=ppo [model.distribution=normal|tanh_normal|truncated_normal|beta]
# Two TORCS instances collect (ports env.port, env.port + 1), evaluation laps run on env.port + 2.
defaults:
  - override /loss: ppo
race:
  laps: 1
collector:
  envs: 2
transforms:
  vecnorm: true            # observation normalisation with running statistics (kept in the checkpoint)
  steer_noise: 0.0         # the anti-copycat noise is for distillation; PPO reads its own steering
total_steps: 200000
checkpoint_every: 10240
eval_every: 10240
