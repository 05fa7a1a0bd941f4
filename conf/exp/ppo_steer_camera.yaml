# @package _global_
# Seed 003's steering task from frames: the policy sees the camera's 50 x 50 RGB frame (seed 003's input, from
# the road view: the bonnet's, the car out of the picture, as seed 003's front-facing camera) through seed 003's
# CNN (racer.models.cnn) and steers; the pedals hold transforms.constant_speed km/h. At 50 x 50 the chase frame is
# mostly the car and the chase_high frame's road ahead a few pixels wide (the views compared: docs/results.md).
# env.camera.width=150 env.camera.height=150 transforms.image_pool=3 renders three times larger and averages
# each 3 x 3 block: the same 50 x 50 input, supersampled (thin edge lines stay as shades; racer.transforms.image_pool).
#   python -m racer.train +exp=ppo_steer_camera model.distribution=beta seed=0
# Each TORCS instance renders under its own Xvfb (racer.envs.torcs.camera). The value network is one linear layer
# on the actor's CNN features (model.share_cnn, as SB3's CnnPolicy shares its features extractor), and the
# gradient steps run on every CPU (collector.update_threads=0: the instances wait while PPO learns); together
# they take the learner to 0.35 of the time of two CNNs on one thread (benchmarks/ppo_camera_learner.py, 2 CPUs).
defaults:
  - ppo_steer
env:
  camera:
    width: 50
    height: 50
    view: road
model:
  share_cnn: true
collector:
  update_threads: 0
transforms:
  image: true
  vecnorm: false           # the image is in [0, 1]; the observation vector is not the policy's input
total_steps: 300000
