"""racer.league: entrants, heats, ranks and ratings by hand; a league on real TORCS writes its ratings."""

import json
import subprocess
import sys

import pytest
import torch

from racer.envs import Opponent, RaceConfig
from racer.evaluation.league import Entrant, Heat, heat_race, heat_ranks, heats, parse_entrants, rate
from racer.models import Student
from racer.transforms import AidsConfig


def test_entrants_are_controllers_files_or_robots_and_bad_ones_are_named(tmp_path):
    ckpt = tmp_path / "s.pt"
    ckpt.write_bytes(b"")
    entrants = parse_entrants(["planner", f"mine@{ckpt}", "inferno:1"])
    assert entrants == [Entrant("planner", "planner"), Entrant("mine", str(ckpt)),
                        Entrant("inferno:1", "inferno:1", Opponent("inferno", 1))]  # fmt: skip
    with pytest.raises(ValueError, match=r"entrant 'nosuch\.pt'.*MODULE:INDEX"):
        parse_entrants(["planner", "nosuch.pt"])
    with pytest.raises(ValueError, match=r"\['planner'\] appear twice"):
        parse_entrants(["planner", "planner"])
    with pytest.raises(ValueError, match="at least two"):
        parse_entrants(["planner"])


def test_heats_race_the_field_or_every_pair_with_a_racer_car_on_seeded_grids():
    entrants = parse_entrants(["planner", "simple", "inferno:1", "olethros:1"])
    field = heats(entrants, "field", 6, seed=0)
    assert len(field) == 6 and all(sorted(h.grid) == [0, 1, 2, 3] for h in field)
    assert len({h.grid for h in field}) > 1  # drawn afresh per race
    assert field == heats(entrants, "field", 6, seed=0) and field != heats(entrants, "field", 6, seed=1)
    pairs = heats(entrants, "pairs", 2, seed=0, background=1)
    # six pairs less inferno-olethros (no racer car to report the standings), twice each; the background robot in each
    assert len(pairs) == 10 and {h.entrants for h in pairs} == {(0, 1), (0, 2), (0, 3), (1, 2), (1, 3)}
    assert all(sorted(h.grid) == sorted(h.entrants + (-1,)) for h in pairs)
    with pytest.raises(ValueError, match="format='cup'"):
        heats(entrants, "cup", 1, 0)
    with pytest.raises(ValueError, match="no entrant is one of racer's cars"):
        heats(parse_entrants(["inferno:1", "olethros:1"]), "field", 1, 0)


def test_a_heats_race_puts_each_car_on_its_grid_slot():
    entrants = parse_entrants(["planner", "simple", "inferno:1"])
    race, racers = heat_race(Heat(0, (0, 1, 2), (2, 1, -1, 0)), entrants,
                             RaceConfig(session="race", opponents=(Opponent("olethros", 1),)))  # fmt: skip
    assert racers == [1, 0] and race.racers == 2 and race.grid == (2, 4)  # simple 2nd, planner 4th on the grid
    assert race.opponents == (Opponent("inferno", 1), Opponent("olethros", 1))  # slots 1 and 3
    assert race.cars == 4


def test_ranks_follow_the_standings_and_a_car_out_of_the_race_ranks_last():
    entrants = parse_entrants(["planner", "simple", "inferno:1"])
    heat = Heat(0, (0, 1, 2), (0, 1, 2))
    standings = [{"module": "scr_server", "index": 1, "position": 1}, {"module": "inferno", "index": 1, "position": 2},
                 {"module": "scr_server", "index": 0, "position": 3}]  # fmt: skip
    cars = [{"car": 0, "finished": True, "end_reason": "NONE", "position": 2},  # the standings decide, one table
            {"car": 1, "finished": False, "end_reason": "RACE_OVER", "position": 1}]  # fmt: skip
    assert heat_ranks(heat, entrants, [0, 1], {"cars": cars, "standings": standings}) == {1: 1, 2: 2, 0: 3}
    cars[1] = {"car": 1, "finished": False, "end_reason": "OFF_TRACK", "position": 1}  # its crash ended the race
    assert heat_ranks(heat, entrants, [0, 1], {"cars": cars, "standings": standings}) == {2: 1, 0: 2, 1: 3}


def test_ratings_rise_with_wins_and_narrow_with_races():
    results = [{"ranks": {"a": 1, "b": 2, "c": 3}}] * 5 + [{"ranks": {"b": 1, "c": 2}}]
    rows = rate(results, ["c", "b", "a"])
    assert [r["entrant"] for r in rows] == ["a", "b", "c"]
    a, b, c = rows
    assert a["mu"] > b["mu"] > c["mu"] and a["wins"] == 5 and b["wins"] == 1 and c["mean_rank"] == pytest.approx(2.83, abs=0.01)
    assert b["races"] == 6 and b["sigma"] < a["sigma"] < 25 / 3  # uncertainty shrinks with each race
    assert a["low"] == pytest.approx(a["mu"] - 1.96 * a["sigma"], abs=1e-3)
    assert rate([], ["x"])[0]["mu"] == 25.0


def test_each_heat_drives_each_car_through_its_own_policys_aids(tmp_path, monkeypatch):
    """The heats put racer's cars on the grid in another order every race; each car keeps its policy's aids."""
    import racer.evaluation.league as league
    from racer.envs import TorcsEnvConfig
    from racer.transforms import TransformsConfig

    seen = []

    def race(policies, names, env, transforms, *args, **kwargs):  # the race's standings: the grid order
        seen.append((names, transforms.aids))
        standings = [{"module": "scr_server", "index": k, "position": k + 1} for k in range(len(names))]
        standings.append({"module": "inferno", "index": 1, "position": len(names) + 1})
        cars = [{"car": k, "finished": True, "end_reason": "NONE"} for k in range(len(names))]
        return {"cars": cars, "standings": standings}

    monkeypatch.setattr(league, "run_races", race)
    entrants = parse_entrants(["a@planner", "b@simple", "inferno:1"])
    own = {"a": AidsConfig(max_gear=7), "b": AidsConfig()}
    transforms = TransformsConfig(aids=(own["a"], own["b"]))
    league.run_league(entrants, {"a": "A", "b": "B"}, TorcsEnvConfig(race=RaceConfig()), transforms, tmp_path,
                      races=6, echo=lambda line: None)  # fmt: skip
    assert {tuple(names) for names, _ in seen} == {("a", "b"), ("b", "a")}  # both orders met
    assert all(aids == tuple(own[n] for n in names) for names, aids in seen)
    seen.clear()
    league.run_league(entrants, {"a": "A", "b": "B"}, TorcsEnvConfig(race=RaceConfig()), transforms, tmp_path / "p",
                      fmt="pairs", races=3, echo=lambda line: None)  # fmt: skip
    alone = [(names, aids) for names, aids in seen if len(names) == 1]  # against inferno 1: one racer car
    assert {names[0] for names, _ in alone} == {"a", "b"} and all(aids == own[names[0]] for names, aids in alone)


@pytest.mark.torcs
def test_a_two_policy_league_on_real_torcs_writes_its_ratings_and_goes_on_where_it_stopped(port, tmp_path):
    """simple (the scripted driver) and an untrained student share each race with inferno 1: the student leaves
    the track at once, which ends the race, and ranks last every time. The student was trained through other
    aids than simple drives with (a 7-speed box): each car drives through its own."""
    torch.manual_seed(0)
    student = tmp_path / "student.pt"
    Student(aids=AidsConfig(max_gear=7).to_dict()).save(student)
    out = tmp_path / "league"
    cmd = [sys.executable, "-m", "racer.league", f"entrants=[simple, untrained@{student}, inferno:1]", "races=2",
           "race.laps=1", "env.timeout_us=0", f"env.port={port}", f"hydra.run.dir={out}"]  # fmt: skip
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-3000:]
    league = json.loads((out / "league.json").read_text())
    assert len(league["results"]) == 2 and all(r["ranks"]["untrained"] == 3 for r in league["results"])
    assert all(sorted(r["grid"]) == sorted(["simple", "untrained", "inferno:1"]) for r in league["results"])
    rows = (out / "ratings.csv").read_text().splitlines()
    assert rows[0].startswith("entrant,mu,sigma,low,high") and rows[-1].startswith("untrained,")
    assert (out / "ratings.png").stat().st_size > 0 and "| untrained |" in (out / "ratings.md").read_text()
    assert "| untrained |" in first.stdout
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "2 of 2 races already in" in again.stdout
    assert json.loads((out / "league.json").read_text())["results"] == league["results"]
    other = subprocess.run(cmd[:-1] + ["races=3", f"hydra.run.dir={out}"], capture_output=True, text=True, timeout=600)
    assert other.returncode == 2 and "holds a league with other settings (races, settings)" in other.stderr
