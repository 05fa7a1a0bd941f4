# python -m racer.tune [n_trials=N] [storage=URL] [workers=N] [key=value ...]
study: racer-teacher
storage: sqlite:///outputs/tune/teacher.db     # or postgresql://user:pass@host/db to share a study
n_trials: 100                                  # trials to add in this run (the study resumes)
workers: null                                  # null = one per CPU core
port: 3201                                     # worker i uses port + i
seed: 0
start: null                                    # a teacher parameter file: a new study's first trial (null = hand-set)
heartbeat:                                     # a killed worker's trial: silent for grace s -> failed, run again once
  interval: 10
  grace: 60
export: outputs/tune/best_teacher.json         # the best parameters, for teacher.params=FILE
trial:
  laps: 3
  score: best                                  # best | first (the standing-start lap)
  fuel_factor: 1.0                             # scoring conditions
  damage_factor: 1.0
  track: corkscrew
  category: road
  car: car1-ow1
  max_ticks: 20000
hydra:
  run:
    dir: outputs/tune/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
