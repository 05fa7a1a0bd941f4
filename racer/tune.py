"""``python -m racer.tune``: search the teacher's (or the planner's) parameters with Optuna (Hydra).

    python -m racer.tune n_trials=200
    python -m racer.tune controller=planner 'tracks=[corkscrew,alpine-1,street-1]' race.laps=1 trial.score=first
    python -m racer.tune controller=planner 'tracks=[corkscrew,street-1]' 'cars=[car1-ow1,p406]' race.laps=1
    python -m racer.tune storage=postgresql://racer@db/racer workers=10
    python -m racer.tune trial.score=first race.laps=1
    python -m racer.tune start=conf/teacher/hillclimb.json      # a new study's first trial
    python -m racer.tune controller=planner start=conf/planner/tuned.json sampler=cmaes sigma0=0.05   # local search
    optuna-dashboard sqlite:///outputs/tune/teacher.db

Each worker races the controller on its own TORCS instance and port; failed laps
score as failures, and a lap's damage costs ``trial.damage_penalty`` s a point; the study lives in ``storage`` and resumes. A trial over
several ``tracks`` (and ``cars``: every track with every car) scores the mean seconds per kilometre of their laps. At the
end the best parameters are written to ``export`` (``python -m racer.evaluate
teacher.params=FILE`` / ``planner.params=FILE`` and ``python -m racer.train
+exp=dagger teacher_params=FILE`` read it) and the trials per hour are printed.
"""

from __future__ import annotations

import os
from pathlib import Path

import hydra
from omegaconf import DictConfig

from racer.conf import TuneConfig, register, to_object
from racer.errors import exit_on_error, run
from racer.atomic import write_json
from racer.envs.torcs.paths import torcs_paths
from racer.tuning.objective import TrialConditions, searches
from racer.tuning.study import Sampling, best_trial, run_study

register()


@hydra.main(config_path="../conf", config_name="tune", version_base="1.3")
@exit_on_error
def main(dcfg: DictConfig) -> dict:
    cfg: TuneConfig = to_object(dcfg)
    search = searches().get(cfg.controller)
    if search is None:
        raise ValueError(f"controller={cfg.controller!r}: choose one of {sorted(searches())}")
    cond = TrialConditions(race=cfg.race, score=cfg.trial.score, max_ticks=cfg.trial.max_ticks, tracks=tuple(cfg.tracks),
                            cars=tuple(cfg.cars), track_cache=cfg.track_cache, damage_penalty=cfg.trial.damage_penalty,
                            practice=cfg.trial.practice, practice_slide=cfg.trial.practice_slide)  # fmt: skip
    for race in cond.races():
        race.validate(torcs_paths())  # a misspelt track fails here, not in every worker
    workers = cfg.workers or os.cpu_count() or 1
    if cfg.n_trials < 1:
        raise ValueError(f"n_trials={cfg.n_trials}: ask for at least one trial")
    beat = (cfg.heartbeat.interval, cfg.heartbeat.grace)
    start = search.load(cfg.start) if cfg.start else None
    name = cfg.study or f"racer-{cfg.controller}"
    sampling = Sampling(cfg.sampler, cfg.sigma0)
    study = run_study(cfg.storage, name, cfg.n_trials, workers, cfg.port, cond, cfg.seed, beat, start,
                      controller=cfg.controller, sampling=sampling)  # fmt: skip
    best = best_trial(study)
    export = Path(cfg.export or f"outputs/tune/best_{cfg.controller}.json")
    write_json(export, search.to_flat(search.from_flat(best.params)))
    print(f"best trial {best.number}: score {best.value:.3f} (laps {best.user_attrs.get('laps')}) -> {export}")
    return {"best": best.value, "trials": len(study.trials)}


if __name__ == "__main__":
    run(main)
