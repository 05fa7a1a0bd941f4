# @package _global_
# Stage 2: distil the planning teacher with its traffic rules (racer.teacher.traffic) into a 68-value student
# among the five inferno robots of race/inferno5, the grid slot drawn anew every episode.
#   python -m racer.train +exp=dagger_traffic
# Episodes are 2-lap races of at most 6,000 ticks, so a DAgger iteration holds about five starts (the
# densest traffic); states near other cars weigh up to 5 times as much (loss.traffic_weight), and the
# opponent sectors reach the network log-scaled (transforms.opponent_encoding), which spreads the near
# field where traffic is decided. Stages are kept by 3 selection races each from the last grid slot
# (select_races: most finished, then least damage; about 2 minutes a stage). The teacher drives by the
# cautious traffic rules (conf/traffic/cautious.yaml). In this preset's run (about 40 minutes) the last
# stage, stages/dagger_12.pt, finished 9 of 10 races from last with damage 1 (the robots' 329); the
# selection races kept DAgger 6 as student.pt (8 of 10, damage 49 against 182). The default rules' kept
# student finished 9 with 611 (166).
defaults:
  - /race@race: inferno5
  - override /loss: dagger
  - override /traffic: cautious
expert: planner
select_races: 3
race:
  laps: 2
transforms:
  stage: 2
  opponent_encoding: log
  preview: [25, 50, 100, 150, 200]
env:
  reward: race
  random_grid: true
  timeout_us: 0
  termination:
    max_ticks: 6000
loss:
  demo_steps: 60000
  iterations: 12
  steps_per_iter: 30000
  epochs: 30
  traffic_weight: 4.0
