# @package _global_
defaults:
  - override /loss: residual_sac
  - override /collector: between_episodes
replay:
  size: 500000
