# @package _global_
# Seed 003's steering task from frames: the policy sees the camera's 50 x 50 RGB frame (seed 003's input) through
# seed 003's CNN (racer.models.cnn) and steers; the pedals hold transforms.constant_speed km/h.
#   python -m racer.train +exp=ppo_steer_camera model.distribution=beta seed=0
# Each TORCS instance renders under its own Xvfb (racer.envs.torcs.camera).
defaults:
  - ppo_steer
env:
  camera:
    width: 50
    height: 50
    view: chase
transforms:
  image: true
  vecnorm: false           # the image is in [0, 1]; the observation vector is not the policy's input
total_steps: 300000
