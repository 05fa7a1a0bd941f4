# @package _global_
# Seed 003's steering task from frames: the policy sees a 50 x 50 RGB frame of the chase_far view (10 m behind the
# car, the road's edges ahead in view) through seed 003's CNN (racer.models.cnn) and steers; the pedals hold
# transforms.constant_speed km/h.
#   python -m racer.train +exp=ppo_steer_camera model.distribution=beta seed=0
# The settings below are the first that lapped (docs/results.md, 2026-12-24, twelfth session: beta, clean evaluation
# laps at 61,440 steps for seed 0 and 71,680 for seed 1; seed 2 none by 82k); each run before them stalled by
# corkscrew's hairpin at about 2,465 m:
# - the frame is rendered at 150 x 150 and each 3 x 3 block averaged (transforms.image_pool=3): the same 50 x 50
#   input, supersampled, so the road's thin edge lines stay as shades (racer.transforms.image_pool);
# - each command is held for 4 ticks (env.action_repeat=4, the frame skip of pixel RL; evaluations hold them tick
#   by tick) and the rewards of a step's ticks are scaled by 0.25 (transforms.reward_scale), one tick's scale;
# - a steering change costs 5 times Eq. 3's 0.1 |steer_t - steer_t-1| (env.reward_weights.steer_rate): without
#   it the policy steered bang-bang (full lock back and forth) before the hairpin and spun there.
# Each TORCS instance renders under its own Xvfb (racer.envs.torcs.camera). The value network is one linear layer
# on the actor's CNN features (model.share_cnn, as SB3's CnnPolicy shares its features extractor), and the
# gradient steps run on every CPU (collector.update_threads=0: the instances wait while PPO learns); together
# they take the learner to 0.35 of the time of two CNNs on one thread (benchmarks/ppo_camera_learner.py, 2 CPUs).
defaults:
  - ppo_steer
env:
  camera:
    width: 150
    height: 150
    view: chase_far
  action_repeat: 4
  reward_weights:
    steer_rate: 5.0
model:
  share_cnn: true
collector:
  update_threads: 0
transforms:
  image: true
  image_pool: 3
  reward_scale: 0.25
  vecnorm: false           # the image is in [0, 1]; the observation vector is not the policy's input
total_steps: 300000
