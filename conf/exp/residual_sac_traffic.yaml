# @package _global_
# Stage 2: residual SAC in traffic. A stage-1 base (base=student.pt) is widened to the 68-value observation
# (its opponent columns start at zero: racer.models.expand), the reward adds the race terms, and the grid
# slot is drawn anew every episode among the five inferno robots of race/inferno5.
defaults:
  - /race@race: inferno5
  - override /loss: residual_sac
  - override /collector: between_episodes
replay:
  size: 500000
eval_every: 10000
select_races: 3            # best_policy.pt: the evaluation whose 3 races from last finished most, then least damage
loss:
  compile: true
transforms:
  stage: 2
env:
  reward: race
  random_grid: true
  timeout_us: 0            # synchronous: a seeded run repeats whatever the machine's load
  termination:
    max_ticks: 15000       # 3 laps of a race (about 11,500 ticks on corkscrew) within one episode
