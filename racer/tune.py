"""``python -m racer.tune``: search the teacher's parameters with Optuna (Hydra).

    python -m racer.tune n_trials=200
    python -m racer.tune storage=postgresql://racer@db/racer workers=10
    python -m racer.tune trial.score=first race.laps=1
    python -m racer.tune start=conf/teacher/hillclimb.json      # a new study's first trial
    optuna-dashboard sqlite:///outputs/tune/teacher.db

Each worker races the teacher on its own TORCS instance and port; failed laps
score as failures; the study lives in ``storage`` and resumes. At the end the
best parameters are written to ``export`` (``python -m racer.evaluate
teacher.params=FILE`` and ``python -m racer.train +exp=dagger teacher_params=FILE``
read it) and the trials per hour are printed.
"""

from __future__ import annotations

import os
from pathlib import Path

import hydra
from omegaconf import DictConfig

from racer.conf import TuneConfig, register, to_object
from racer.errors import exit_on_error
from racer.teacher import TeacherParams
from racer.tuning.objective import TrialConditions
from racer.tuning.study import run_study

register()


@hydra.main(config_path="../conf", config_name="tune", version_base="1.3")
@exit_on_error
def main(dcfg: DictConfig) -> dict:
    cfg: TuneConfig = to_object(dcfg)
    cond = TrialConditions(race=cfg.race, score=cfg.trial.score, max_ticks=cfg.trial.max_ticks)
    workers = cfg.workers or os.cpu_count() or 1
    if cfg.n_trials < 1:
        raise ValueError(f"n_trials={cfg.n_trials}: ask for at least one trial")
    beat = (cfg.heartbeat.interval, cfg.heartbeat.grace)
    start = TeacherParams.load(cfg.start) if cfg.start else None
    study = run_study(cfg.storage, cfg.study, cfg.n_trials, workers, cfg.port, cond, cfg.seed, beat, start)
    best = study.best_trial
    params = TeacherParams.from_flat(best.params)
    params.save(Path(cfg.export))
    laps = best.user_attrs.get("laps", [])
    print(f"best trial {best.number}: score {best.value:.3f} (laps {[round(x, 3) for x in laps]}) -> {cfg.export}")
    return {"best": best.value, "trials": len(study.trials)}


if __name__ == "__main__":
    main()
