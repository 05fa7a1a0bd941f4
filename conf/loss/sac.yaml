name: sac
lr: 3.0e-4
gamma: 0.99
tau: 0.005
alpha_init: 1.0
fixed_alpha: false         # automatic entropy, target -dim(A)
