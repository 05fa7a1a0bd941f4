# python -m racer.tune [n_trials=N] [storage=URL] [workers=N] [key=value ...]
# The schema is racer.conf.TuneConfig: a trial is the race (race.*, 3 laps by default) plus its score
# (trial.score=best|first, trial.max_ticks, trial.damage_penalty s per damage point); storage is SQLite (WAL) or any Optuna RDB URL.
defaults:
  - tune_schema
  - _self_

hydra:
  run:
    dir: outputs/tune/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
