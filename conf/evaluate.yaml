# python -m racer.evaluate [policy=teacher|checkpoint|simple|run] [checkpoint=PATH] [run=DIR] [key=value ...]
# Standing-start laps under scoring conditions (fuel and damage factor 1, the
# standard 10 ms reply timeout) on corkscrew with car1-ow1 by default.
policy: teacher            # teacher | checkpoint | simple | run
checkpoint: null           # a student checkpoint, for policy=checkpoint
run: null                  # a racer.train sac / residual_sac run folder, for policy=run
run_weights: last          # last (its last checkpoint) | best (the weights of its fastest evaluation lap)
teacher:
  params: null             # JSON of teacher parameters (e.g. the Optuna export); null = hand-set defaults
laps: 1
max_ticks: 12000           # bail-out: 240 s of simulated time
race:
  track: corkscrew
  category: road
  car: car1-ow1
  fuel_factor: 1.0
  damage_factor: 1.0
  opponents: []            # e.g. [{module: inferno, index: 1}]
env:
  port: 3001
  timeout_us: 10000        # league conditions; 0 = synchronous
aids: {}                   # overrides of racer.transforms.AidsConfig, added with +: +aids.upshift_rpm=8200
threads: 1                 # torch intra-op threads (1: per-step inference never waits on a busy core)
stage: 1                   # observation stage of the policy (1: 32 values, 2: 68)
telemetry:
  format: parquet          # parquet | csv
  plots: true
reference: null            # telemetry file of a reference lap, for the corner table's deltas
hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
