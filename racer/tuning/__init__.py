"""The teacher's parameter search: trials (``objective``) and the Optuna study (``python -m racer.tune``)."""
