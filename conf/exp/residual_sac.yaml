# @package _global_
defaults:
  - override /loss: residual_sac
  - override /collector: between_episodes
replay:
  size: 500000
eval_every: 10000          # a deterministic evaluation lap at the first episode end after every 10k steps (evals.csv)
