# @package _global_
defaults:
  - override /loss: residual_sac
  - override /collector: between_episodes
replay:
  size: 500000
eval_every: 10000          # a deterministic evaluation lap at the first episode end after every 10k steps (evals.csv)
loss:
  compile: true            # the gradient step through torch.compile (racer.training.update); compiles in the first update
