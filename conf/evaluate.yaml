# python -m racer.evaluate [policy=teacher|checkpoint|simple|run] [checkpoint=PATH] [run=DIR] [key=value ...]
# Standing-start laps under scoring conditions (fuel and damage factor 1, the standard 10 ms reply
# timeout) on corkscrew with car1-ow1 by default. The schema is racer.conf.EvaluateConfig: race.* is the
# race (race.laps laps are driven), env.* the port, timeout and end predicates, transforms.aids.* override
# the aids the policy brings, transforms.stage its observation stage.
# Races in traffic: +race=inferno5 (or race.opponents=[{module: inferno, index: 1}, ...]), races=N,
# env.random_grid=true, 'rivals=[student.pt, run_dir]' for racer's other cars (racer.evaluation.races).
# telemetry.races=true: every tick of every race (telemetry/race_NN.parquet); telemetry.expert=planner|teacher
# adds that expert's action on each state beside the car's own (not executed; with traffic=... its rules).
defaults:
  - evaluate_schema
  - traffic: racing
  - _self_

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
