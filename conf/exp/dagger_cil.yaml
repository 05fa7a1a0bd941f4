# @package _global_
# Conditional imitation (seeds 001 and 002) on a race track: the planner executes the high-level commands of
# transforms.commands (follow_line, keep_left, keep_right by segments of the lap) and DAgger distils it into a
# conditional student; model picks the network (cil_branched: one head per command, seed 001's CILRS;
# cil_early / cil_late: seed 002's injection of the command with the inputs / after the trunk).
#   python -m racer.train +exp=dagger_cil                      # branched
#   python -m racer.train +exp=dagger_cil model=cil_late
#   python -m racer.evaluate policy=checkpoint checkpoint=<run>/student.pt env.timeout_us=0   # success per command
defaults:
  - override /loss: dagger
  - override /model: cil_branched
expert: planner
transforms:
  commands: true
  lap_clock: false
  preview: [10, 25, 50, 75, 100, 150, 200]   # the track model's curvature ahead, as the main job's base reads it
