# python -m racer.train +exp=NAME [group=option] [key=value ...]
defaults:
  - env: torcs
  - transforms: default
  - model: sac
  - loss: sac
  - collector: per_step
  - replay: memmap
  - logger: csv
  - _self_

total_steps: 100000        # environment steps of the whole run
seed: 0
threads: 1                 # torch intra-op threads. 1: a per-step policy call never waits for a second thread on a
                           # core TORCS or another job holds (2 threads on a busy 2-core machine: 5 ms a layer)
resume: null               # a run folder to continue (its last checkpoint)
checkpoint_every: 5000     # environment steps between checkpoints
eval_every: 0              # a deterministic evaluation episode at the first episode end after every eval_every steps (0 = never)
eval_max_ticks: 6000
base: null                 # residual_sac: the frozen base (a student checkpoint); null = build or reuse one:
base_build:                # ... by DAgger from the shipped teacher parameters, cached by its settings
  teacher_params: conf/teacher/hillclimb.json
  demo_steps: 20000
  epochs: 30
  iterations: 2            # DAgger iterations after BC (0 = BC only)
  steps_per_iter: 5000
  cache: null              # null = ~/.cache/racer/bases
teacher_params: null       # bc / dagger / da_rb: the teacher's parameter file (null = hand-set defaults)

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
