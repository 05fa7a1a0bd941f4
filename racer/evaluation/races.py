"""Races in traffic: N races of racer's cars among built-in robots, with a result per car and race.

:func:`run_races` drives one policy per racer car (``race.racers`` of them, in
index order) through the transform stack, race after race, and writes into
``out_dir``:

    races.csv        one row per racer car and race (:class:`CarResult`'s fields)
    standings.csv    every car of every race when it ended (robots included: their damage; time: the race clock)
    races.json       the conditions, the rows, the standings and the totals per policy (:func:`summarise`)
    positions.png    each racer car's race position over the race, one line per race
    telemetry/       with ``telemetry``: race_01.parquet, ... one row per car and tick (with ``experts``,
                     an expert's action beside each car's own)

With ``experts``, races.json also holds ``expert_gap`` per policy (:func:`expert_gap`): how far its actions
were from the expert's, by how near the nearest other car was.
With ``transforms.commands``, races.json holds ``commands`` per policy: each high-level command's success over
its cars' segments (:func:`racer.transforms.command.command_success`; with ``transforms.command_set=traffic``
the passes on the commanded side and the segments held without one).

A car's race ends when it has driven ``race.laps`` laps (its finishing
position is its ``racePos`` on that tick) or when its episode ends: a car out of
the race is parked where it stopped while the others race on (the env's
``retire``), its position the one it held then. The race
runs in TORCS with one lap more (:func:`racer.evaluation.attempt_race`), so
the last counted lap ends on a sensor message, and it ends for every car once
all racer cars are done: the robots' standings (and damage) are those of that
moment. Files are written atomically.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase

from racer.atomic import write_csv, write_json
from racer.envs import SYNC, TorcsEnvConfig
from racer.envs.reward import DAMAGE_WEIGHT, OVERTAKE_BONUS
from racer.protocol import OPPONENT_RANGE
from racer.envs.step import advance
from racer.envs.termination import EndReason
from racer.laps import decimal_seconds, attempt_race
from racer.evaluation.report import save_figure
from racer.evaluation.telemetry import check_format, tick_row, write_rows
from racer.keys import ACTION, CONTACT, END_REASON, EXPERT_ACTION, EXPERT_PASS, LAP_TIME, NEXT, POLICY_PASS, SCR
from racer.task import make_env
from racer.teacher.traffic import pass_side
from racer.transforms import TransformsConfig
from racer.transforms.command import command_success, describe_success, find_command_transform

Policy = Callable[[TensorDictBase], TensorDictBase]
SAMPLE_TICKS = 50  # one position sample a second for the plot
SELECT_SEED = 1  # selection_races' seed, apart from racer.evaluate's default races (seed 0)


@dataclass
class CarResult:
    """One racer car in one race.

    Attributes:
        race: 0-based race number. car: racer car (0 = ``race.driver_index``). policy: its label.
        start: grid slot (1-based, the position at the start). position: at the finish, or where its race ended.
        finished: drove all the race's laps. gained: ``start - position``.
        laps: s, each completed lap. best_lap: s (None before a lap). laps_led: laps completed in first place.
        contacts: contacts with other cars (:data:`racer.envs.reward.CONTACT_DISTANCE`). damage: points when the
            race ended (a car that finished before the last racer car drives on until then).
        distance: m raced (SCR's distRaced) when its race ended.
        end_reason: ``NONE`` when finished, else why its episode ended (``TIME_LIMIT``: the tick limit).
        field_damage: the robots' mean damage when the race ended (None without robots).
    """

    race: int
    car: int
    policy: str
    start: int
    position: int
    finished: bool = False
    gained: int = 0
    laps: list[float] = field(default_factory=list)
    best_lap: float | None = None
    laps_led: int = 0
    contacts: int = 0
    damage: float = 0.0
    distance: float = 0.0
    end_reason: str = "NONE"
    field_damage: float | None = None


def _actions(policies: Sequence[Policy], td: TensorDictBase) -> torch.Tensor:
    """Each policy's action for its row of a batched td (one policy: the whole td), each on its own copy."""
    if len(policies) == 1:
        return policies[0](td.copy()).get(ACTION)
    return torch.stack([p(td[i].clone()).get(ACTION) for i, p in enumerate(policies)])


def _pass_sides(experts: Sequence[Policy], cars: int) -> torch.Tensor:
    """Each car's expert's :attr:`racer.teacher.traffic.Traffic.pass_side` after it acted (0 for an expert
    without a traffic view), shaped like one car's or the batch's ``(cars, 1)``."""
    return _sides([pass_side(e) for e in experts], cars)


def _decided_passes(policies: Sequence[Policy], cars: int) -> torch.Tensor | None:
    """Each car's branched student's own pass decision after it acted (its ``pass_side``; 0 for a policy that
    decides none), shaped as :func:`_pass_sides`; None when no car's policy decides one."""
    sides = [getattr(p, "pass_side", None) for p in policies]
    if all(s is None for s in sides):
        return None
    return _sides([0 if s is None else int(s.reshape(-1)[0]) for s in sides], cars)


def _sides(sides: Sequence[int], cars: int) -> torch.Tensor:
    return torch.tensor(sides, dtype=torch.int64).reshape((cars, 1) if cars > 1 else (1,))


def race_once(env, policies: Sequence[Policy], labels: Sequence[str], laps: int, number: int, max_ticks: int,
              experts: Sequence[Policy] | None = None,
              record: Callable[[TensorDictBase], None] | None = None) -> tuple[list[CarResult], list[list[int]]]:  # fmt: skip
    """One race on ``env`` (its batch: the racer cars, or none for one car); returns each car's result and its
    position every :data:`SAMPLE_TICKS` ticks. ``experts`` (one per car) label every state the cars act on
    (``"expert_action"``, not executed, and ``"expert_pass"``, the side of the pass it has under way); a
    branched student's own decision is ``"policy_pass"``; ``record`` sees every tick's td (after the step,
    before the next)."""
    n = len(policies)
    td = env.reset()
    start = td.get((SCR, "racePos")).reshape(n).long().tolist()
    cars = [CarResult(number, i, labels[i], start[i], start[i]) for i in range(n)]
    trace = [[s] for s in start]
    done = [False] * n
    for tick in range(1, max_ticks + 1):
        if experts is not None:
            td.set(EXPERT_ACTION, _actions(experts, td))
            td.set(EXPERT_PASS, _pass_sides(experts, n))
        td.set(ACTION, _actions(policies, td))
        decided = _decided_passes(policies, n)
        if decided is not None:
            td.set(POLICY_PASS, decided)
        td = env.step(td)
        if record is not None:
            record(td)
        nxt = td.get(NEXT)
        pos = nxt.get((SCR, "racePos")).reshape(n).long().tolist()
        lap = nxt.get(LAP_TIME).reshape(n)
        contact = nxt.get(CONTACT).reshape(n).tolist()
        damage = nxt.get((SCR, "damage")).reshape(n).tolist()
        distance = nxt.get((SCR, "distRaced")).reshape(n).tolist()
        reason = nxt.get(END_REASON).reshape(n).tolist()
        for i, car in enumerate(cars):
            car.damage = damage[i]  # a car that finished drives on until the last racer car is done
            if done[i]:
                continue
            car.position, car.contacts = pos[i], car.contacts + contact[i]
            car.distance = round(distance[i], 2)
            if lap[i] > 0:
                car.laps.append(decimal_seconds(lap[i]))
                car.laps_led += pos[i] == 1
                if len(car.laps) >= laps:
                    car.finished, done[i] = True, True
            if not done[i] and reason[i] != EndReason.NONE:
                car.end_reason, done[i] = EndReason(reason[i]).name, True
        if tick % SAMPLE_TICKS == 0:
            for i in range(n):
                trace[i].append(pos[i])
        if all(done):
            break
        td = advance(td)
    for i, car in enumerate(cars):
        if not done[i]:
            car.end_reason = EndReason.TIME_LIMIT.name
        car.gained = car.start - car.position
        car.best_lap = min(car.laps) if car.laps else None
    return cars, trace


def run_races(
    policies: Sequence[Policy],
    labels: Sequence[str],
    env_config: TorcsEnvConfig,
    transforms: TransformsConfig,
    out_dir: Path,
    races: int = 10,
    seed: int = 0,
    echo: Callable[[str], None] = print,
    track=None,
    telemetry: str | None = None,
    experts: Sequence[Policy] | None = None,
) -> dict:
    """Drive ``races`` races of ``env_config.race`` (``race.racers`` cars, one policy each) and write the files
    of the module docstring; returns the summary (``races.json``).

    ``telemetry`` (``"parquet"`` or ``"csv"``; None: none) writes ``telemetry/race_NN.EXT`` after each race,
    one row per car and tick (``car``, ``tick``, then :func:`racer.evaluation.telemetry.tick_row`'s columns);
    ``experts`` (one policy per car, e.g. the planning teacher) add their action on every state the cars act on
    (``expert_steer``, ``expert_accel_brake``), which is never executed: the races are those without them.

    ``env_config.random_grid`` draws racer's grid slots anew for each race (seeded by ``seed``); otherwise
    ``race.grid`` holds. torch's generator is seeded per race (:func:`race_seed`), so the stack's random parts
    (``transforms.start_noise``: distinct races from one slot) repeat with ``seed``. The tick limit of each race
    is ``env_config.termination.max_ticks``."""
    race = env_config.race
    if len(policies) != race.racers or len(labels) != race.racers:
        raise ValueError(f"{len(policies)} policies for race.racers={race.racers}: give one policy per racer car")
    if races < 1:
        raise ValueError(f"races={races}: run at least one race")
    if experts is not None and len(experts) != race.racers:
        raise ValueError(f"{len(experts)} experts for race.racers={race.racers}: give one expert per racer car")
    if telemetry is not None:
        check_format(telemetry)
    config = replace(env_config, race=attempt_race(race), retire=True)
    env = make_env(config, transforms, track=track)
    env.transform.eval()
    env.set_seed(seed)
    instance = env.base_env.lanes[0].instance
    rows, traces, standings = [], [], []
    gaps: dict[str, list[np.ndarray]] = {label: [] for label in labels}
    try:
        for number in range(races):
            torch.manual_seed(race_seed(seed, number))  # the stack's random parts (start noise) repeat per race
            ticks: list[dict] = []
            record = None if telemetry is None and experts is None else lambda td: _record(ticks, td, race.racers)
            cars, trace = race_once(env, policies, labels, race.laps, number, config.termination.max_ticks,
                                    experts, record)  # fmt: skip
            # at once: a server with a reply timeout drives the cars on with their last command until it ends
            env.reset()  # ends this race in TORCS, which logs every car's standing
            table = instance.standings()
            if telemetry is not None:
                write_rows(Path(out_dir) / "telemetry" / f"race_{number + 1:02d}.{telemetry}", ticks)
            if experts is not None:
                for car, label in enumerate(labels):
                    gaps[label].append(gap_samples([r for r in ticks if r["car"] == car]))
            robots = [s.damage for s in table if s.module != "scr_server"]
            for car in cars:
                car.field_damage = sum(robots) / len(robots) if robots else None
            standings += [{"race": number, **asdict(s)} for s in table]
            rows += cars
            traces.append(trace)
            echo("race {}: ".format(number + 1) + "; ".join(
                f"{c.policy} P{c.start} -> P{c.position}{'' if c.finished else ' (' + c.end_reason + ')'}, "
                f"best {c.best_lap or 0:.3f} s, {c.contacts} contact(s), damage {c.damage:.0f}" for c in cars
            ))  # fmt: skip
        commanded = find_command_transform(env)
    finally:
        env.close()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(out_dir / "races.csv", [asdict(r) for r in rows])
    if standings:
        write_csv(out_dir / "standings.csv", standings)
    plot_positions(traces, labels, race.cars, out_dir / "positions.png")
    summary = {"race": asdict(race), "random_grid": env_config.random_grid, "seed": seed,
               "totals": summarise(rows), "cars": [asdict(r) for r in rows], "standings": standings}  # fmt: skip
    if experts is not None:
        summary["expert_gap"] = {label: expert_gap(np.concatenate(g)) for label, g in gaps.items()}
    if commanded is not None:
        summary["commands"] = {label: command_success([s for car, name in enumerate(labels) if name == label
                                                       for s in commanded.scores(car)], commanded.names)
                               for label in dict.fromkeys(labels)}  # fmt: skip
        for label, success in summary["commands"].items():
            echo(f"commands ({label}): {describe_success(success)}")
    write_json(out_dir / "races.json", summary)
    return summary


#: m, the upper edges of the bands of the nearest other car's distance that :func:`expert_gap` reports; the last
#: holds the ticks with nobody in range too
GAP_BANDS = (5.0, 10.0, 20.0, 50.0, OPPONENT_RANGE)


def gap_samples(rows: Sequence[dict]) -> np.ndarray:
    """``(n, 3)`` float64 of telemetry rows with an expert's action (:func:`racer.evaluation.telemetry.tick_row`):
    the nearest other car's distance (m, the least of ``opponents_0`` .. ``opponents_35``), then ``|steer -
    expert's|`` and ``|accel-brake - expert's|``."""
    out = np.empty((len(rows), 3))
    for i, r in enumerate(rows):
        nearest = min(r[f"opponents_{k}"] for k in range(36))
        steer, pedal = r["action_steer"] - r["expert_steer"], r["action_accel_brake"] - r["expert_accel_brake"]
        out[i] = nearest, abs(steer), abs(pedal)
    return out


def expert_gap(samples: np.ndarray) -> dict[str, dict]:
    """Per band of :data:`GAP_BANDS` (``"0-5 m"``, ``"5-10 m"``, ..., ``"50-200 m"``) of :func:`gap_samples`'
    rows: ``ticks`` and the mean ``steer`` and ``accel_brake`` gaps (None for a band without ticks). A student
    that imitates its teacher well far from other cars and badly near them shows it here."""
    out, low = {}, 0.0
    for high in GAP_BANDS:
        rows = samples[(samples[:, 0] >= low) & ((samples[:, 0] < high) | (high == GAP_BANDS[-1]))]
        mean = rows[:, 1:].mean(0).round(4).tolist() if len(rows) else [None, None]
        out[f"{low:g}-{high:g} m"] = {"ticks": len(rows), "steer": mean[0], "accel_brake": mean[1]}
        low = high
    return out


def _record(rows: list[dict], td: TensorDictBase, cars: int) -> None:
    """Append one telemetry row per racer car of a race's tick (``td``: batched by car, or one car's)."""
    tick = len(rows) // cars
    for car in range(cars):
        rows.append({"car": car, "tick": tick, **tick_row(td if cars == 1 else td[car])})


def selection_races(policy: Policy, env_config: TorcsEnvConfig, transforms: TransformsConfig, out_dir: Path,
                    races: int, noise: float, lap_ticks: int, track=None) -> dict:  # fmt: skip
    """``races`` races of one racer car from the last grid slot of ``env_config.race``, its steer perturbed by
    N(0, ``noise``) over each start (``transforms.start_noise``) so the races differ, seeded by
    :data:`SELECT_SEED`, each within ``lap_ticks`` ticks a lap: a trainer's choice among its policies. Writes
    :func:`run_races`'s files into ``out_dir``; returns ``races_finished``, ``race_damage`` (mean points),
    ``race_position`` (mean) and ``race_time`` (s, the mean race time of the finished races; None without
    one), the fields of :func:`selection_key`. The server waits for every command
    (``timeout_us`` :data:`~racer.envs.SYNC`), so the races repeat whatever the machine's load, and torch's global
    random state is left as it was."""
    race = env_config.race
    termination = replace(env_config.termination, max_ticks=lap_ticks * race.laps)
    config = replace(env_config, race=replace(race, grid=(race.cars,)), random_grid=False, termination=termination,
                     timeout_us=SYNC)  # fmt: skip
    with torch.random.fork_rng(devices=[]):  # run_races seeds torch per race
        summary = run_races([policy], ["policy"], config, replace(transforms, start_noise=noise), out_dir,
                            races=races, seed=SELECT_SEED, echo=lambda line: None, track=track)  # fmt: skip
    totals = summary["totals"]["policy"]
    times = [sum(c["laps"]) for c in summary["cars"] if c["finished"]]
    return {"races_finished": totals["finished"], "race_damage": round(totals["mean_damage"], 1),
            "race_position": round(totals["mean_position"], 2),
            "race_time": round(sum(times) / len(times), 3) if times else None}  # fmt: skip


def selection_score(row: dict) -> float:
    """A selection row's race score, in the stage-2 reward's units: :data:`racer.envs.reward.OVERTAKE_BONUS` per
    position (the races start from one slot, so a better mean position is that many places gained) less
    :data:`racer.envs.reward.DAMAGE_WEIGHT` per point of mean damage: a place is worth 200 points of damage."""
    return -OVERTAKE_BONUS * float(row["race_position"]) - DAMAGE_WEIGHT * float(row["race_damage"])


def selection_key(row: dict) -> tuple:
    """The order of :func:`selection_races`' results, best first: most races finished, then the best
    :func:`selection_score` (positions gained against damage), then the shortest mean race time (a row without
    one, or of an older run, last)."""
    time = row.get("race_time")
    return -int(row["races_finished"]), -selection_score(row), float(time) if time not in (None, "") else math.inf


def race_seed(seed: int, number: int) -> int:
    """torch's seed for race ``number`` of a run seeded ``seed``: a race repeats whatever raced before it."""
    return int(np.random.SeedSequence([seed, number]).generate_state(1)[0])


def summarise(rows: Sequence[CarResult]) -> dict[str, dict]:
    """Per policy label: races, finishes with the 95 % Wilson interval of the finishing rate
    (:func:`racer.stats.proportion_ci`), mean position, mean positions gained, the position distribution
    (position -> races), laps led, contacts and mean damage, beside the robots' mean damage."""
    from racer.stats import proportion_ci  # SciPy, imported when a summary is made

    out = {}
    for label in dict.fromkeys(r.policy for r in rows):
        mine = [r for r in rows if r.policy == label]
        field_damage = [r.field_damage for r in mine if r.field_damage is not None]
        distribution: dict[int, int] = {}
        for r in mine:
            distribution[r.position] = distribution.get(r.position, 0) + 1
        finished = sum(r.finished for r in mine)
        out[label] = {
            "races": len(mine),
            "finished": finished,
            "finish_rate_ci": [round(x, 3) for x in proportion_ci(finished, len(mine))],
            "mean_position": sum(r.position for r in mine) / len(mine),
            "mean_gained": sum(r.gained for r in mine) / len(mine),
            "positions": dict(sorted(distribution.items())),
            "laps_led": sum(r.laps_led for r in mine),
            "contacts": sum(r.contacts for r in mine),
            "mean_damage": sum(r.damage for r in mine) / len(mine),
            "field_mean_damage": sum(field_damage) / len(field_damage) if field_damage else None,
            "best_lap": min((r.best_lap for r in mine if r.best_lap), default=None),
        }
    return out


def results_table(rows: Sequence[CarResult]) -> str:
    """The per-race table as text, one line per car and race."""
    head = f"{'race':>4} {'policy':<24} {'grid':>4} {'pos':>4} {'gain':>5} {'laps':>4} {'best':>8} {'led':>3} " \
           f"{'cont':>4} {'dmg':>6} {'robots':>6}  end"  # fmt: skip
    lines = [head]
    for r in rows:
        fd = f"{r.field_damage:.0f}" if r.field_damage is not None else "-"
        lines.append(f"{r.race + 1:>4} {r.policy[:24]:<24} {r.start:>4} {r.position:>4} {r.gained:>+5} "
                     f"{len(r.laps):>4} {r.best_lap or 0:>8.3f} {r.laps_led:>3} {r.contacts:>4} {r.damage:>6.0f} "
                     f"{fd:>6}  {'finished' if r.finished else r.end_reason}")  # fmt: skip
    return "\n".join(lines)


def plot_positions(traces: list[list[list[int]]], labels: Sequence[str], cars: int, path: Path) -> Path:
    """positions.png: each racer car's position (1 at the top) against race time, one thin line per race."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for trace in traces:
        for i, positions in enumerate(trace):
            ax.step(range(len(positions)), positions, where="post", lw=1, alpha=0.6, color=colours[i % len(colours)],
                    label=labels[i] if trace is traces[0] else None)  # fmt: skip
    ax.set(xlabel="race time (s)", ylabel="position", ylim=(cars + 0.5, 0.5), yticks=range(1, cars + 1),
           title=f"race positions over {len(traces)} race(s)")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    return save_figure(fig, path)


__all__ = ["CarResult", "GAP_BANDS", "expert_gap", "gap_samples", "plot_positions", "race_once", "results_table",
           "run_races", "selection_key", "selection_races", "selection_score", "summarise"]
