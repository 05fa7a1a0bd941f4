# @package _global_
# Seed 003's task: the policy steers, the pedals hold transforms.constant_speed km/h, the first
# transforms.start_noise_ticks ticks of each episode carry steering noise, and leaving the track ends the
# episode (a success is a completed lap that never left it).
#   python -m racer.train +exp=ppo_steer model.distribution=beta seed=0
defaults:
  - ppo
transforms:
  constant_speed: 60.0
  start_noise: 0.1
env:
  termination:
    off_track_pos: 1.0
    off_track_ticks: 0
    max_ticks: 15000
total_steps: 100000
checkpoint_every: 8192
eval_every: 8192
eval_max_ticks: 15000
