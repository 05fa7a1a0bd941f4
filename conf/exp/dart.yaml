# @package _global_
# DART (seed 000; Laskey et al. 2017): the expert drives every iteration with noise fitted to the learner's errors.
#   python -m racer.train +exp=dart
defaults:
  - override /loss: dart
