backend: wandb
project: racer
log_every: 1000
