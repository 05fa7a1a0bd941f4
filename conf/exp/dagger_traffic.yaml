# @package _global_
# Stage 2: distil the planning teacher with its traffic rules (racer.teacher.traffic) into a 68-value student
# among the five inferno robots of race/inferno5, the grid slot drawn anew every episode.
#   python -m racer.train +exp=dagger_traffic
# Episodes are 2-lap races of at most 6,000 ticks, so a DAgger iteration holds about five starts (the
# densest traffic); states near other cars weigh up to 11 times as much (loss.traffic_weight: 1 + 10 (1 -
# d / 20 m)), and the opponent sectors reach the network log-scaled (transforms.opponent_encoding), which
# spreads the near field where traffic is decided. The planner's practice slows its plan where the car slid
# more than 20 degrees (practice_slide), so it does not lead a following car into a slide. Every stage
# races 3 selection races from the last grid slot (select_races; about 2 minutes a stage), and student.pt
# is the stage they rank first (loss.keep=best, the default). In the run of 2026-12-20 they kept DAgger 9:
# from last it finished all 10 races of racer.evaluate seed 0 and of seed 2, P4 each time, without a
# contact (docs/results.md, "Racing in traffic"). The teacher drives by the cautious traffic rules
# (conf/traffic/cautious.yaml). The run takes about an hour here.
defaults:
  - /race@race: inferno5
  - override /loss: dagger
  - override /traffic: cautious
expert: planner
practice_slide: 20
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
  traffic_weight: 10.0
