"""racer's Optuna sweeper for Hydra multiruns (``hydra/sweeper=optuna``): :mod:`.optuna_sweeper`."""
