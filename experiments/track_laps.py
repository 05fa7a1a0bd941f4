"""Standing-start laps of several policies on several tracks: the results table of lap time and damage.

    python experiments/track_laps.py planner pretrained/corkscrew.pt --tracks corkscrew
    python experiments/track_laps.py planner student=outputs/train/X/student.pt residual=outputs/train/Y --tracks dev
    python experiments/track_laps.py planner pretrained/generalist.pt --tracks unseen --out outputs/experiments/unseen
    python experiments/track_laps.py planner --tracks corkscrew,a-speedway,dirt-1 --cars car1-ow1,p406
    python experiments/track_laps.py planner tried=planner:study.json --tracks dev

A policy is ``planner`` (the shipped planner, practised), ``planner:FILE.json`` (the planner with those parameters), a student checkpoint (a ``.pt`` file: ``policy=checkpoint``)
or a racer.train run folder (``policy=run``, its last weights; ``NAME=best:DIR`` for its ``best_policy.pt``), each
optionally named ``NAME=SPEC``. ``--tracks`` takes ``dev`` (the six road development tracks), ``unseen`` (the
fourteen road circuits held out for validation), or names separated by commas (of any category: road, oval,
dirt); ``--cars`` cars separated by commas (default: car1-ow1), every track with every car. Every lap is one
``python -m racer.evaluate ... race.track=T race.category=C race.car=CAR env.timeout_us=0`` (synchronous: the
same lap to the millisecond on a rerun), each in its own folder, skipped when done; a track and car without a
cached model gets a warm-up lap first.

Writes ``track_laps.csv|md``: per track (and car), the built-in robots' lap where ``--robots`` (default
``experiments/data/robot_laps.json``) has one, each policy's lap (s; empty without one), damage and the
difference in percent to the robot's and, beside the first policy's, to that one; and the number of clean laps
(no damage, never off the track) per policy. ``--publish NAME`` copies the table to ``docs/results/NAME/``.
"""

from __future__ import annotations

import json
from pathlib import Path

from common import ROOT, Job, arguments, publish, run_jobs, write_table

from racer.envs.torcs.paths import torcs_paths
from racer.envs.torcs.race_file import track_categories

DEV = ("corkscrew", "alpine-1", "e-track-2", "wheel-1", "ruudskogen", "street-1")
UNSEEN = ("e-track-1", "e-track-3", "e-track-4", "e-track-6", "forza", "g-track-1", "g-track-2", "g-track-3",
          "alpine-2", "brondehach", "eroad", "aalborg", "ole-road-1", "wheel-2")  # fmt: skip


def policy_overrides(spec: str) -> tuple[str, ...]:
    """racer.evaluate's overrides of a policy spec (module docstring)."""
    if spec == "planner":
        return ("policy=planner",)
    if spec.startswith("planner:"):
        return ("policy=planner", f"planner.params={Path(spec.removeprefix('planner:')).resolve()}")
    weights = "best" if spec.startswith("best:") else "last"
    path = Path(spec.removeprefix("best:"))
    if path.is_dir():
        return ("policy=run", f"run={path.resolve()}", f"run_weights={weights}")
    if path.is_file():
        return ("policy=checkpoint", f"checkpoint={path.resolve()}")
    raise SystemExit(f"error: policy {spec!r}: give planner, a student checkpoint file or a racer.train run folder")


def category(track: str) -> str:
    """The install's category folder of ``track`` (road, oval, dirt, ...)."""
    found = track_categories(torcs_paths(), track)
    if not found:
        raise SystemExit(f"error: track {track!r} is not installed (no tracks/*/{track} in the TORCS data)")
    return found[0]


def main() -> None:
    parser = arguments(__doc__, "track_laps", 3601)
    parser.add_argument("policies", nargs="+", help="planner, FILE.pt, RUN_DIR or best:RUN_DIR, each as NAME=SPEC")
    parser.add_argument("--tracks", default="dev", help="dev, unseen, or track names separated by commas")
    parser.add_argument("--cars", default="car1-ow1", help="cars separated by commas; every track with every car")
    parser.add_argument("--max-ticks", type=int, default=None, help="tick limit of each attempt (default: the env's)")
    parser.add_argument("--robots", type=Path, default=ROOT / "experiments" / "data" / "robot_laps.json",
                        help="the built-in robots' laps to compare with (JSON: {'laps': {'CAR/TRACK': {...}}})")
    args = parser.parse_args()
    robots = json.loads(args.robots.read_text())["laps"] if args.robots.name else {}
    limit = (f"env.termination.max_ticks={args.max_ticks}",) if args.max_ticks else ()
    tracks = {"dev": DEV, "unseen": UNSEEN}.get(args.tracks) or tuple(args.tracks.split(","))
    named = [p.split("=", 1) if "=" in p else [Path(p).stem if p != "planner" else p, p] for p in args.policies]
    cars = tuple(args.cars.split(","))
    courses = [(car, track) for track in tracks for car in cars]

    def folder(car: str, track: str) -> str:  # one car keeps the folders of before --cars
        return track if cars == ("car1-ow1",) else f"{car}/{track}"

    jobs = {(name, car, track): Job(
        args.out, f"{name}/{folder(car, track)}", "racer.evaluate",
        (*policy_overrides(spec), f"race.track={track}", f"race.category={category(track)}", f"race.car={car}",
         "env.timeout_us=0", "telemetry.plots=false", *limit),
    ) for name, spec in named for car, track in courses}  # fmt: skip
    run_jobs(list(jobs.values()), args.port, args.parallel)
    rows, clean = [], {name: 0 for name, _ in named}
    for car, track in courses:
        row, first = ({"track": track} if cars == ("car1-ow1",) else {"car": car, "track": track}), None
        robot = robots.get(f"{car}/{track}", {})
        if robots:
            row |= {"robot": robot.get("robot"), "robot lap": robot.get("lap"), "robot damage": robot.get("damage")}
        for name, _ in named:
            summary = json.loads((jobs[name, car, track].folder / "summary.json").read_text())
            first_lap = summary["laps"][0] if summary["laps"] else {}
            lap, damage = first_lap.get("time"), first_lap.get("damage")
            row[f"{name} lap"], row[f"{name} damage"] = lap, damage
            if robots:
                row[f"{name} vs robot %"] = round(100 * (lap / robot["lap"] - 1), 2) if lap and robot else None
            if first is None:
                first = lap
            elif lap is not None and first is not None:
                row[f"{name} vs {named[0][0]} %"] = round(100 * (lap / first - 1), 2)
            clean[name] += lap is not None and damage == 0 and first_lap.get("off_track_time") == 0
        rows.append(row)
    columns = list(dict.fromkeys(k for r in rows for k in r))
    rows = [{c: r.get(c) for c in columns} for r in rows]
    counts = {f"{name} lap": f"{n} clean of {len(courses)}" for name, n in clean.items()}
    rows.append({c: counts.get(c) for c in columns} | {"track": "clean laps"})
    print(write_table(rows, args.out, "track_laps", f"Standing-start laps on {args.tracks}"))
    publish(args.out, args.publish)


if __name__ == "__main__":
    main()
