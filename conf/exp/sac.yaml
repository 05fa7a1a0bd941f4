# @package _global_
defaults:
  - override /loss: sac
  - override /collector: per_step
