# @package _global_
defaults:
  - override /loss: bc
