# @package _global_
defaults:
  - override /loss: sac
  - override /collector: per_step
loss:
  compile: true            # the gradient step through torch.compile (racer.training.update); compiles in the first update
