# A standard field: five built-in `inferno` robots (indices 1-5: car1-ow1, p406, car1-trb1, car2-trb1,
# car3-trb1), racer's car starting last, 3 laps of a TORCS race session on corkscrew.
#   python -m racer.evaluate +race=inferno5 policy=checkpoint checkpoint=PATH
session: race
laps: 3
opponents:
  - {module: inferno, index: 1}
  - {module: inferno, index: 2}
  - {module: inferno, index: 3}
  - {module: inferno, index: 4}
  - {module: inferno, index: 5}
grid: [6]
