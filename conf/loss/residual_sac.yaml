name: residual_sac
lr: 1.0e-4
gamma: 0.99
tau: 0.005
alpha_init: 0.02
fixed_alpha: true
alpha_n: 2.5
beta_start: 100.0
beta_steps: 400000
delta: [0.15, 0.50]
demo: null                 # D_demo of the anchor: a distillation dataset/ folder (null = the dataset/ next to base)
