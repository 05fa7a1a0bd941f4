# @package _global_
# Stage 2: residual SAC in traffic. A stage-1 base (base=student.pt) is widened to the 68-value observation
# (its opponent columns start at zero: racer.models.expand); a stage-2 base (a +exp=dagger_traffic student)
# is taken as it is. The reward adds the race terms, with a damage point costing four times Eq. 3's 0.025
# (env.reward_weights.damage), the grid slot is drawn anew every episode among the five inferno robots of
# race/inferno5, and each episode's start has the steer noise N(0, 0.3) for 3 s.
#   python -m racer.train +exp=residual_sac_traffic base=<dagger_traffic run>/student.pt
# The race is race/inferno5's 3 laps, as racer.evaluate's: inferno fuels its car for the race's laps plus one, so in a
# shorter race the robots are lighter and race differently. Training episodes end at 8,000 ticks (about two
# laps); the selection races run the whole race. 40k steps took 31 to 58 minutes here. The anchor to the
# demonstrations (loss.beta_steps) fades to 0 over the run. On pretrained/traffic.pt the last weights finished
# P3.03 from last against the base's P3.97, damage 25 a race against its 33 (pretrained/traffic_finetune.pt,
# docs/results.md, 2026-12-22); with the seed's damage weight and 2-lap races they finished P2.80 with damage
# 100, and with an anchor that held (beta_steps 400,000) every fine-tune had raced as its base.
defaults:
  - /race@race: inferno5
  - override /loss: residual_sac
  - override /collector: between_episodes
total_steps: 40000
replay:
  size: 40000
collector:
  warmup_steps: 3000
eval_every: 10000
select_races: 3            # best_policy.pt: the evaluation whose 3 races from last finished most, then scored best (places gained against damage)
loss:
  compile: true
  beta_steps: 40000        # = total_steps: the anchor is gone by the run's end
transforms:
  stage: 2
  start_noise: 0.3
env:
  reward: race
  reward_weights:
    damage: 4.0
  random_grid: true
  timeout_us: 0            # synchronous: a seeded run repeats whatever the machine's load
  termination:
    max_ticks: 8000
