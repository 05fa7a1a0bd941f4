# @package _global_
# Conditional imitation in traffic: +exp=dagger_traffic's races among the five inferno robots with the traffic
# commands of transforms.command_set=traffic (pass_left, pass_right, hold by segments of the race), which the
# planner executes (racer.teacher.traffic: the commanded side only, or no pass); DAgger distils it into a
# conditional student (model=cil_branched: one head per command; cil_early / cil_late as in dagger_cil).
#   python -m racer.train +exp=dagger_cil_traffic
#   python -m racer.evaluate +race=inferno5 policy=checkpoint checkpoint=<run>/student.pt transforms.start_noise=0.3 \
#       env.timeout_us=0       # races.json: each command's passes on its side and the segments held
defaults:
  - /exp/dagger_traffic
  - override /model: cil_branched
transforms:
  commands: true
  command_set: traffic
