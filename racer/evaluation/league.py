"""A league: racer's policies and built-in robots raced against each other, with a rating per entrant.

An entrant is ``SPEC`` or ``NAME@SPEC`` (NAME labels it; the spec itself otherwise):

    planner, teacher, simple     racer's controllers (``racer.evaluate policy=...``)
    PATH                         a student checkpoint (a file) or a racer.train run folder
    MODULE:INDEX                 a built-in TORCS robot, e.g. inferno:1 or olethros:1

:func:`heats` lays out the races: ``field`` puts every entrant in every race,
``pairs`` races every pair of entrants with at least one of racer's cars
(racer's robot reports the standings) ``races`` times each. Each race draws
its grid afresh (a permutation of its cars, the background robots of
``race.opponents`` included, seeded by the league's seed and the race's
number). A race ends when racer's cars are done (:mod:`racer.evaluation.races`):
the entrants are ranked by their position then, except that a racer car whose
episode ended early (off the track, damaged, stuck) ranks behind every car
still racing. :func:`rate` turns the ranks, race after race, into Weng-Lin
ratings (openskill's Plackett-Luce model, a Bayesian rating in TrueSkill's
family: ``mu`` and its uncertainty ``sigma``, 25 and 25/3 before any race).

Files in ``out_dir``:

    league.json     the settings, every race's entrants, grid and ranks, and the ratings
    ratings.csv     one row per entrant: mu, sigma, the 95 % interval mu +- 1.96 sigma, races, wins, mean rank
    ratings.md      the same as a table, best first (by mu - 3 sigma)
    ratings.png     mu with its interval, per entrant
    races/NNN/      each race's files (races.csv, standings.csv, ...)

``league.json`` is written after every race, so a league run again into the same folder with the same settings
goes on after its last race.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from itertools import combinations
from pathlib import Path

import numpy as np

from racer.atomic import write_csv, write_json, write_text
from racer.envs import Opponent, RaceConfig, TorcsEnvConfig
from racer.evaluation.races import Policy, run_races
from racer.evaluation.report import save_figure
from racer.transforms import TransformsConfig

FORMATS = ("field", "pairs")
#: The controllers an entrant may name (racer.evaluate's policy=).
CONTROLLERS = ("planner", "teacher", "simple")
#: The interval reported beside each rating: mu +- Z sigma.
Z = 1.96


@dataclass(frozen=True)
class Entrant:
    """One entrant. label: its name in the tables. spec: what drives it (module docstring). robot: the
    built-in robot, or None for one of racer's cars."""

    label: str
    spec: str
    robot: Opponent | None = None


def parse_entrants(specs: Sequence[str]) -> list[Entrant]:
    """The entrants of ``specs`` (module docstring); ValueError naming a spec that is none of the kinds, or two
    entrants of one label."""
    out = []
    for text in specs:
        label, _, spec = text.partition("@") if "@" in text and not Path(text).exists() else (text, "", text)
        label, spec = label.strip() or spec, spec.strip()
        module, _, index = spec.partition(":")
        if spec in CONTROLLERS or Path(spec).exists():
            out.append(Entrant(label, spec))
        elif index.isdigit() and module and not Path(module).exists():
            out.append(Entrant(label, spec, Opponent(module, int(index))))
        else:
            raise ValueError(f"entrant {text!r}: name one of {CONTROLLERS}, a student checkpoint or racer.train run "
                             "folder that exists, or a built-in robot as MODULE:INDEX (e.g. inferno:1)")  # fmt: skip
    labels = [e.label for e in out]
    twice = sorted({x for x in labels if labels.count(x) > 1})
    if twice:
        raise ValueError(f"entrants {twice} appear twice: give each entrant once, or name them apart (NAME@SPEC)")
    if len(out) < 2:
        raise ValueError(f"{len(out)} entrant(s): a league needs at least two")
    return out


@dataclass(frozen=True)
class Heat:
    """One race of the league: its number, the entrants in it (indices into the entrants) and the grid, every car
    of the race in grid order (entrant indices, then -1 - k for background robot k)."""

    number: int
    entrants: tuple[int, ...]
    grid: tuple[int, ...]


def heats(entrants: Sequence[Entrant], fmt: str, races: int, seed: int, background: int = 0) -> list[Heat]:
    """The league's races in order (module docstring), each grid a seeded permutation of its cars."""
    if fmt not in FORMATS:
        raise ValueError(f"format={fmt!r}: choose one of {FORMATS}")
    if races < 1:
        raise ValueError(f"races={races}: race each heat at least once")
    if not any(e.robot is None for e in entrants):
        raise ValueError("no entrant is one of racer's cars: racer's robot reports the standings, so a league needs "
                         "at least one (planner, a checkpoint, a run)")  # fmt: skip
    if fmt == "field":
        groups = [tuple(range(len(entrants)))] * races
    else:
        pairs = [p for p in combinations(range(len(entrants)), 2) if any(entrants[i].robot is None for i in p)]
        groups = [p for p in pairs for _ in range(races)]
    out = []
    for number, group in enumerate(groups):
        cars = list(group) + [-1 - k for k in range(background)]
        rng = np.random.default_rng(np.random.SeedSequence([seed, number]))
        out.append(Heat(number, tuple(group), tuple(int(c) for c in rng.permutation(cars))))
    return out


def heat_race(heat: Heat, entrants: Sequence[Entrant], race: RaceConfig) -> tuple[RaceConfig, list[int]]:
    """The race of ``heat`` (``race`` with its grid: racer's cars in grid order, the robots around them; the
    background robots are ``race.opponents``), and the entrant index of each of racer's cars in index order."""
    racers = [c for c in heat.grid if c >= 0 and entrants[c].robot is None]
    opponents = tuple(entrants[c].robot if c >= 0 else race.opponents[-1 - c] for c in heat.grid
                      if c < 0 or entrants[c].robot is not None)  # fmt: skip
    slots = tuple(heat.grid.index(c) + 1 for c in racers)
    return replace(race, racers=len(racers), opponents=opponents, grid=slots), racers


def heat_ranks(heat: Heat, entrants: Sequence[Entrant], racers: Sequence[int], summary: dict,
               driver_index: int = 0) -> dict[int, int]:  # fmt: skip
    """Each entrant of the heat's rank (1 first) among the heat's entrants, from the race's summary
    (:func:`racer.evaluation.run_races`): every car's position in its standings (racer's car ``k`` is
    ``scr_server`` index ``driver_index + k``), a racer car whose episode ended early behind the rest."""
    cars = {racers[c["car"]]: c for c in summary["cars"]}
    table = {(s["module"], s["index"]): s["position"] for s in summary["standings"]}
    key = {}
    for i in heat.entrants:
        robot = entrants[i].robot
        car = cars.get(i)
        name = ("scr_server", driver_index + car["car"]) if robot is None else (robot.module, robot.index)
        if name not in table:
            raise RuntimeError(f"{entrants[i].label} ({name[0]} {name[1]}) is missing from the race's standings "
                               f"{sorted(table)}")  # fmt: skip
        out = car is not None and not car["finished"] and car["end_reason"] not in ("RACE_OVER", "TIME_LIMIT")
        key[i] = (out, table[name])
    order = sorted(heat.entrants, key=lambda i: key[i])
    return {i: order.index(i) + 1 for i in heat.entrants}


def rate(results: Sequence[dict], labels: Sequence[str]) -> list[dict]:
    """Weng-Lin ratings (openskill's Plackett-Luce) of ``labels`` from ``results`` in order, each a race's
    ``{"ranks": {label: rank}}``; one row per label: ``mu``, ``sigma``, ``low``/``high`` (mu -+ 1.96 sigma),
    ``ordinal`` (mu - 3 sigma), ``races``, ``wins``, ``mean_rank``. Best first by ``ordinal``."""
    from openskill.models import PlackettLuce

    model = PlackettLuce()
    ratings = {label: model.rating(name=label) for label in labels}
    for result in results:
        names = list(result["ranks"])
        teams = model.rate([[ratings[n]] for n in names], ranks=[result["ranks"][n] for n in names])
        for name, (rating,) in zip(names, teams):
            ratings[name] = rating
    rows = []
    for label in labels:
        r = ratings[label]
        mine = [res["ranks"][label] for res in results if label in res["ranks"]]
        rows.append({"entrant": label, "mu": round(r.mu, 3), "sigma": round(r.sigma, 3),
                     "low": round(r.mu - Z * r.sigma, 3), "high": round(r.mu + Z * r.sigma, 3),
                     "ordinal": round(r.ordinal(), 3), "races": len(mine), "wins": mine.count(1),
                     "mean_rank": round(sum(mine) / len(mine), 2) if mine else None})  # fmt: skip
    return sorted(rows, key=lambda row: -row["ordinal"])


def ratings_markdown(rows: Sequence[dict]) -> str:
    """The ratings as a Markdown table, best first."""
    lines = ["| entrant | rating (mu) | 95 % interval | sigma | races | wins | mean rank |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for r in rows:
        rank = "-" if r["mean_rank"] is None else f"{r['mean_rank']:.2f}"
        lines.append(f"| {r['entrant']} | {r['mu']:.2f} | {r['low']:.2f} to {r['high']:.2f} | {r['sigma']:.2f} | "
                     f"{r['races']} | {r['wins']} | {rank} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def plot_ratings(rows: Sequence[dict], path: Path) -> Path:
    """ratings.png: each entrant's mu with its 95 % interval, best at the top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 0.5 * len(rows) + 1.5))
    y = np.arange(len(rows))[::-1]
    mu = np.array([r["mu"] for r in rows])
    ax.errorbar(mu, y, xerr=Z * np.array([r["sigma"] for r in rows]), fmt="o", capsize=4)
    ax.set(yticks=y, yticklabels=[r["entrant"] for r in rows], xlabel="rating (mu, 95 % interval)",
           title=f"league ratings over {max(r['races'] for r in rows)} race(s) per entrant at most")  # fmt: skip
    ax.grid(alpha=0.3, axis="x")
    return save_figure(fig, path)


def run_league(entrants: Sequence[Entrant], policies: dict[str, Policy], env_config: TorcsEnvConfig,
               transforms: TransformsConfig, out_dir: Path, fmt: str = "field", races: int = 20, seed: int = 0,
               track=None, echo: Callable[[str], None] = print, settings: dict | None = None) -> dict:  # fmt: skip
    """Race the league of ``entrants`` (``policies``: each racer entrant's policy by label, sharing
    ``transforms``, whose aids are one for all or a tuple in ``policies``' order) on ``env_config.race`` (its
    opponents: background robots, unrated) and write the files of the module docstring; returns league.json's
    content. ``settings`` (JSON-able) are stored beside the races; a
    folder whose league.json holds other settings is refused rather than mixed with this league's races."""
    out_dir = Path(out_dir)
    race = env_config.race
    plan = heats(entrants, fmt, races, seed, background=len(race.opponents))
    labels = [e.label for e in entrants]
    key = {"entrants": [asdict(e) for e in entrants],
           "format": fmt, "races": races, "seed": seed, "race": asdict(race), "settings": settings or {}}
    done = _resume(out_dir / "league.json", key, len(plan))
    if done:
        echo(f"league: {len(done)} of {len(plan)} races already in {out_dir / 'league.json'}; going on")
    car_aids = dict(zip(policies, transforms.aids)) if isinstance(transforms.aids, tuple) else None
    for heat in plan[len(done):]:
        config, racers = heat_race(heat, entrants, race)
        names = [entrants[i].label for i in racers]
        aids = transforms.aids if car_aids is None else tuple(car_aids[n] for n in names)  # in the heat's car order
        aids = aids[0] if isinstance(aids, tuple) and len(aids) == 1 else aids
        summary = run_races([policies[n] for n in names], names, replace(env_config, race=config, random_grid=False),
                            replace(transforms, aids=aids),
                            out_dir / "races" / f"{heat.number + 1:03d}", races=1, seed=seed, track=track,
                            echo=lambda line: None)  # fmt: skip
        ranks = heat_ranks(heat, entrants, racers, summary, race.driver_index)
        grid = [labels[c] if c >= 0 else f"{race.opponents[-1 - c].module}:{race.opponents[-1 - c].index}"
                for c in heat.grid]  # fmt: skip
        done.append({"race": heat.number + 1, "grid": grid,
                     "ranks": {labels[i]: r for i, r in sorted(ranks.items(), key=lambda kv: kv[1])},
                     "cars": summary["cars"]})  # fmt: skip
        _write(out_dir, key, done, labels, len(plan))
        order = ", ".join(f"{r}. {name}" for name, r in done[-1]["ranks"].items())
        echo(f"race {heat.number + 1}/{len(plan)}: {order}")
    if not (out_dir / "ratings.csv").is_file():
        _write(out_dir, key, done, labels, len(plan))
    return _summary(key, done, labels, len(plan))


def _summary(key: dict, done: list[dict], labels: Sequence[str], planned: int) -> dict:
    return {**key, "planned": planned, "results": done, "ratings": rate(done, labels)}


def _write(out_dir: Path, key: dict, done: list[dict], labels: Sequence[str], planned: int) -> None:
    summary = _summary(key, done, labels, planned)
    rows = summary["ratings"]
    write_csv(out_dir / "ratings.csv", rows)
    write_text(out_dir / "ratings.md", ratings_markdown(rows))
    plot_ratings(rows, out_dir / "ratings.png")
    write_json(out_dir / "league.json", summary)


def _resume(path: Path, key: dict, planned: int) -> list[dict]:
    """The races already run into ``path`` by a league of the same settings (empty when there is none)."""
    import json

    if not path.is_file():
        return []
    try:
        old = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not a league's file ({e}); race into another folder") from None
    theirs = {k: old.get(k) for k in key}
    if json.loads(json.dumps(key)) != theirs:
        differ = sorted(k for k in key if json.loads(json.dumps(key[k])) != old.get(k))
        raise ValueError(f"{path} holds a league with other settings ({', '.join(differ)}); race into another folder "
                         "(hydra.run.dir=...) or give the same settings to go on with it")  # fmt: skip
    return list(old.get("results", []))[:planned]


__all__ = ["CONTROLLERS", "Entrant", "FORMATS", "Heat", "heat_race", "heat_ranks", "heats", "parse_entrants",
           "plot_ratings", "rate", "ratings_markdown", "run_league"]
