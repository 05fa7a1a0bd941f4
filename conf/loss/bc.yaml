name: bc
demo_steps: 50000          # teacher transitions (seed 004: 5e5)
iterations: 0
steps_per_iter: 0
mix: 0.5
alpha: 0.5
criterion: brake
epochs: 50
batch_size: 1024
lr: 1.0e-3
val_fraction: 0.2
patience: 10
corner_weight: 4.0         # k of Eq. 7
