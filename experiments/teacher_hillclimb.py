"""A small random hill-climb over the teacher's controller and aids knobs: a baseline for the Optuna search.

    python experiments/teacher_hillclimb.py --seed 1 --trials 25 --out conf/teacher/hillclimb.json

Each trial perturbs 3 random knobs of the best point so far by a factor in
[0.8, 1.25] (clipped to their bounds), drives one standing-start lap of
corkscrew under scoring conditions (fuel and damage 1, synchronous) and keeps
the point when the lap is clean (no tick off track) and faster. The trial is
``racer.tune``'s (``racer.tuning.objective.run_trial``) with one lap. Prints every
trial; writes the best point as a teacher parameter file
(``python -m racer.evaluate teacher.params=FILE`` loads it).
"""

from __future__ import annotations

import argparse
import random

from racer.envs import RaceConfig
from racer.teacher import SPACE, TeacherParams
from racer.tuning.objective import TrialConditions, run_trial


def clean_lap(params: TeacherParams, port: int) -> float | None:
    """Lap time of a clean standing-start lap, or None (the trial of ``racer.tune`` with one lap)."""
    result = run_trial(params, port, TrialConditions(race=RaceConfig(laps=1), score="first"))
    return result.laps[0] if result.laps else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--trials", type=int, default=25)
    parser.add_argument("--port", type=int, default=3001)
    parser.add_argument("--out", default="teacher_hillclimb.json")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    knobs = [k for k in SPACE if not k.startswith("seg_")]
    best = TeacherParams()
    best_time = clean_lap(best, args.port)
    print(f"start: {best_time:.3f} s")
    for trial in range(args.trials):
        point = best.to_flat()
        for k in rng.sample(knobs, 3):
            _, low, high = SPACE[k]
            point[k] = min(high, max(low, point[k] * rng.uniform(0.8, 1.25)))
        candidate = TeacherParams.from_flat(point)
        time = clean_lap(candidate, args.port)
        kept = time is not None and time < best_time
        print(f"trial {trial}: {'no clean lap' if time is None else f'{time:.3f} s'}{'  (best)' if kept else ''}", flush=True)
        if kept:
            best, best_time = candidate, time
    best.save(args.out)
    print(f"best {best_time:.3f} s -> {args.out}")


if __name__ == "__main__":
    main()
