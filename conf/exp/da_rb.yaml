# @package _global_
defaults:
  - override /loss: da_rb
