"""A small random hill-climb over the teacher's controller and aids knobs: a baseline for the Optuna search.

    python experiments/teacher_hillclimb.py --seed 1 --trials 25 --out conf/teacher/hillclimb.json

Each trial perturbs 3 random knobs of the best point so far by a factor in
[0.8, 1.25] (clipped to their bounds), drives one standing-start lap of
corkscrew under scoring conditions (fuel and damage 1, synchronous) and keeps
the point when the lap is clean (no tick off track) and faster. Prints every
trial; writes the best point as a teacher parameter file
(``python -m racer.evaluate teacher.params=FILE`` loads it).
"""

from __future__ import annotations

import argparse
import random

from torchrl.envs import TransformedEnv

from racer.envs import RaceConfig, TorcsEnv
from racer.teacher import SPACE, Teacher, TeacherParams
from racer.transforms import TransformsConfig, build_transforms


def clean_lap(params: TeacherParams, port: int) -> float | None:
    """Lap time of a clean standing-start lap, or None (off track, crashed, or no lap in 140 s)."""
    env = TransformedEnv(TorcsEnv(port=port, race=RaceConfig(laps=1)), build_transforms(TransformsConfig(aids=params.aids())))
    try:
        td = env.rollout(7000, Teacher(params), break_when_any_done=True)
    finally:
        env.close()
    laps = td["next", "lap_time"].flatten()
    off = (td["next", "scr", "trackPos"].abs() > 1).any()
    return laps.max().item() if (laps > 0).any() and not off else None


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
