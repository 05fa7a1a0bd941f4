backend: csv               # csv | wandb (wandb also writes the CSV; offline unless WANDB_MODE or a key says otherwise)
project: racer
log_every: 1000            # environment steps between loss rows
