# @package _global_
# SMILe (seed 000; Ross and Bagnell 2010): a stochastic mixture of every iteration's student drives and races.
#   python -m racer.train +exp=smile
defaults:
  - override /loss: smile
