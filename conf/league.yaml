# python -m racer.league 'entrants=[planner, student@PATH.pt, inferno:1, olethros:1]' [races=N] [format=field|pairs]
# The schema is racer.conf.LeagueConfig: racer's policies (planner, teacher, simple, student checkpoints,
# racer.train run folders) and built-in robots (MODULE:INDEX) race each other on race.track (corkscrew, 3 laps by
# default) under the standard 10 ms reply timeout, each race from a freshly drawn grid with the start noise
# N(0, 0.3) on racer's cars; race.opponents=[...] adds unrated background robots. Writes league.json,
# ratings.csv, ratings.md and ratings.png; run it again into the same folder (hydra.run.dir=DIR) to go on.
defaults:
  - league_schema
  - traffic: racing
  - _self_

hydra:
  run:
    dir: outputs/league/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
