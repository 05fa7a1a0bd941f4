# @package _global_
# A minute-long smoke run of the main job: +exp=residual_sac_smoke
# (a tiny BC base of 400 steps of the planner, after its warm-up and practice, cached apart from the real one,
# then 300 residual steps).
defaults:
  - residual_sac
total_steps: 300
checkpoint_every: 0
eval_max_ticks: 100
collector:
  warmup_steps: 150
replay:
  size: 5000
base_build:
  loss:
    demo_steps: 400
    epochs: 1
    iterations: 0
loss:
  compile: false           # a 300-step smoke: not worth the compile
