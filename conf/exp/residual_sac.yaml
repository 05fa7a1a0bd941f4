# @package _global_
# The main job: python -m racer.train +exp=residual_sac
# Without base=, its base is built first (once, cached by its settings under ~/.cache/racer/bases): the shipped
# planner (conf/planner/tuned.json) learns the track from a warm-up lap and practises, then DAgger distils it into
# a student that reads the track model's curvature ahead (base_build.preview). Its demonstrations carry DART
# noise (base_build.loss.expert_noise in conf/train.yaml: N(0, 0.05) on the steer, held 10 ticks), so the
# student also sees the planner bring the car back to its line. Residual SAC then trains on that base on
# race.track (corkscrew).
defaults:
  - override /loss: residual_sac
  - override /collector: between_episodes
total_steps: 30000
replay:
  size: 500000
eval_every: 5000           # a deterministic evaluation lap at the first episode end after every 5k steps (evals.csv)
collector:
  warmup_steps: 5000       # the untrained residual's steps before the first update
loss:
  compile: true            # the gradient step through torch.compile (racer.training.update); compiles in the first update
