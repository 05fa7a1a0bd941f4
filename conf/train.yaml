# python -m racer.train +exp=NAME [group=option] [key=value ...]
# The schema is racer.training.config.TrainConfig (registered by racer.conf): every key below and on the
# command line is one of its fields, so a typo is an error naming the key. Groups: loss (sac, residual_sac, ppo,
# bc, dagger, da_rb, dart, smile), model (mlp, cil_branched, cil_early, cil_late), collector (per_step,
# between_episodes, ray), logger (csv, wandb); presets in exp/.
defaults:
  - train_schema
  - loss: sac
  - model: mlp
  - collector: per_step
  - logger: csv
  - loss@base_build.loss: dagger   # residual_sac's automatic base: the dagger option with a smaller budget
  - traffic: racing
  - _self_

base_build:                       # (racer.training.config.BaseBuildConfig: the planner, the preview, the budget)
  loss:
    demo_steps: 40000
    epochs: 30
    iterations: 2
    steps_per_iter: 10000
    expert_noise: 0.05             # DART: N(0, 0.05) on the planner's executed steer, each draw held 10 ticks
    expert_noise_ticks: 10

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
