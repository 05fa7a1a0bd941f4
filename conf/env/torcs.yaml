# TorcsEnv: training runs synchronous (no tick on a stale command while the learner computes)
port: 3001
timeout_us: 0
track: corkscrew
category: road
car: car1-ow1
laps: 2
fuel_factor: 1.0
damage_factor: 1.0
max_ticks: 9000            # predicate (v): 180 s
