name: dagger
demo_steps: 50000          # teacher transitions (seed 004: 5e5)
iterations: 5
steps_per_iter: 20000     # learner steps per iteration (seed 004: 1e5)
mix: 0.5                   # the teacher acts with probability mix ** iteration
alpha: 0.5
criterion: brake
epochs: 50
batch_size: 1024
lr: 1.0e-3
val_fraction: 0.2
patience: 10
corner_weight: 4.0         # k of Eq. 7
