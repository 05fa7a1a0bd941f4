# The planning teacher's traffic rules as racer.teacher.traffic.TrafficRules sets them (the default):
# the rules that finished every race from last in the traffic tables (docs/results.md).
