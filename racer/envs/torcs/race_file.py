"""The TORCS race file: racer's SCR cars, built-in robots, the grid and the session.

:class:`RaceConfig` describes the race (track, car, laps, fuel and damage
factors, the session type, racer's cars, the built-in opponents and the grid);
:func:`race_xml` writes it as a TORCS race file and :func:`robot_xml` writes
the ``scr_server`` driver list that puts the car under every index.

The race file lists ``races`` identical sessions. racer's robot answers
``meta 1`` by ending the race, so TORCS starts the next one at the grid and
waits for the clients; when the list runs out TORCS exits and its owner starts
a fresh process.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from xml.sax.saxutils import quoteattr

from racer.envs.torcs.paths import TorcsPaths


SESSIONS = ("practice", "race")
#: Driver modules that are no opponent: racer's own (``racers=N``) and TORCS's human driver (no console races).
NOT_OPPONENTS = ("scr_server", "human")


@dataclass
class Opponent:
    """A built-in TORCS robot on the grid, e.g. ``Opponent("inferno", 1)`` (drives car1-ow1).

    ``index`` is one of the robot's own driver indices (``drivers/MODULE/MODULE.xml``; each drives the car
    that file names: inferno 1 car1-ow1, inferno 2 p406, ...)."""

    module: str
    index: int


def robot_indices(drivers_dir, module: str) -> list[int]:
    """The driver indices ``drivers_dir/MODULE/MODULE.xml`` lists (empty when the file is missing)."""
    xml = drivers_dir / module / f"{module}.xml"
    if not xml.is_file():
        return []
    text = xml.read_text(errors="replace")
    block = text[text.find('name="index"') :]
    return sorted({int(i) for i in re.findall(r'<section name="(\d+)">', block)})


def track_categories(paths: TorcsPaths, track: str) -> list[str]:
    """The category folders (road, oval, dirt, ...) of the install that hold ``track``."""
    return sorted(p.parent.name for p in (paths.datadir / "tracks").glob(f"*/{track}") if p.is_dir())


@dataclass
class RaceConfig:
    """A race: racer's SCR cars and built-in robots on one grid.

    Attributes:
        track: track name, e.g. ``"corkscrew"``.
        category: track category folder: ``"road"``, ``"oval"`` or ``"dirt"``.
        car: car of the SCR driver, e.g. ``"car1-ow1"``.
        laps: laps of each race (a race ends with ``***shutdown***`` after them).
        session: ``"practice"`` (the default: time trials) or ``"race"`` (TORCS's race rules: standings,
            corner-cutting penalties, the race ends once every car has finished).
        fuel_factor: fuel consumption factor, 0 to 5 (1 = scoring conditions).
        damage_factor: damage factor, 0 to 5 (1 = scoring conditions).
        driver_index: scr_server index of racer's first car, 0-9; it listens on the instance's ``port``.
        racers: racer's SCR cars in the race: indices ``driver_index .. driver_index + racers - 1`` on
            ports ``port .. port + racers - 1``.
        opponents: built-in robots, in grid order.
        grid: the 1-based grid slots of racer's cars (one per car, in index order); empty puts them first
            (slots 1 .. racers). The opponents fill the other slots in their order.
        races: identical races listed in the race file; each restart uses one.
    """

    track: str = "corkscrew"
    category: str = "road"
    car: str = "car1-ow1"
    laps: int = 1
    fuel_factor: float = 1.0
    damage_factor: float = 1.0
    session: str = "practice"
    driver_index: int = 0
    racers: int = 1
    opponents: tuple[Opponent, ...] = ()
    grid: tuple[int, ...] = ()
    races: int = 200

    def __post_init__(self) -> None:
        # a list from a config file, too, and dicts of Opponent's fields (a Gymnasium env's keyword arguments)
        self.opponents = tuple(Opponent(**o) if isinstance(o, dict) else o for o in self.opponents)
        self.grid = tuple(self.grid)

    @property
    def cars(self) -> int:
        """Cars on the grid: racer's and the opponents."""
        return self.racers + len(self.opponents)

    @property
    def slots(self) -> tuple[int, ...]:
        """The 1-based grid slot of each of racer's cars."""
        return self.grid or tuple(range(1, self.racers + 1))

    def alone(self) -> RaceConfig:
        """This track, car and conditions with one of racer's cars alone on it (a practice session)."""
        return replace(self, session="practice", racers=1, opponents=(), grid=())

    def drivers(self) -> list[tuple[str, int]]:
        """(module, index) of every car in grid order."""
        racer = dict(zip(self.slots, range(self.driver_index, self.driver_index + self.racers)))
        robots = iter(self.opponents)
        out = []
        for slot in range(1, self.cars + 1):
            if slot in racer:
                out.append(("scr_server", racer[slot]))
            else:
                o = next(robots)
                out.append((o.module, o.index))
        return out

    def validate(self, paths: TorcsPaths | None = None) -> None:
        """Raise ValueError naming the bad value and the accepted ones."""
        if self.laps < 1:
            raise ValueError(f"laps={self.laps}: a race needs at least 1 lap")
        for name in ("fuel_factor", "damage_factor"):
            v = getattr(self, name)
            if not 0.0 <= v <= 5.0:
                raise ValueError(f"{name}={v}: TORCS accepts 0 to 5 (1 = scoring conditions)")
        if self.session not in SESSIONS:
            raise ValueError(f"session={self.session!r}: TORCS sessions racer runs are {SESSIONS}")
        if self.racers < 1:
            raise ValueError(f"racers={self.racers}: a race needs at least one of racer's cars")
        if not 0 <= self.driver_index or self.driver_index + self.racers > 10:
            raise ValueError(
                f"driver_index={self.driver_index}, racers={self.racers}: scr_server has indices 0-9, so "
                "driver_index + racers may be at most 10"
            )
        if self.grid and (len(self.grid) != self.racers or len(set(self.grid)) != len(self.grid)
                          or not all(1 <= g <= self.cars for g in self.grid)):  # fmt: skip
            raise ValueError(
                f"grid={list(self.grid)}: give one distinct slot in 1..{self.cars} (the cars on the grid) for "
                f"each of racer's {self.racers} car(s), or leave it empty to put them first"
            )
        if self.races < 1:
            raise ValueError(f"races={self.races}: the race file needs at least one race")
        if paths is not None:
            tracks = paths.datadir / "tracks" / self.category
            if not (tracks / self.track).is_dir():
                known = sorted(p.name for p in tracks.iterdir()) if tracks.is_dir() else []
                elsewhere = track_categories(paths, self.track)
                hint = f"; it is in category {elsewhere[0]!r}: set race.category={elsewhere[0]}" if elsewhere else ""
                raise ValueError(f"track {self.track!r} is not in category {self.category!r}{hint}; known: {known}")
            if not (paths.datadir / "cars" / self.car).is_dir():
                known = sorted(p.name for p in (paths.datadir / "cars").iterdir())
                raise ValueError(f"car {self.car!r} is not installed; known cars: {known}")
            robots = paths.datadir / "drivers"
            for o in self.opponents:
                if o.module in NOT_OPPONENTS or not (paths.overlay / "drivers" / o.module).is_dir():
                    known = sorted(p.name for p in (paths.overlay / "drivers").iterdir() if p.name not in NOT_OPPONENTS)
                    raise ValueError(
                        f"opponent robot {o.module!r} is not installed; known robots: {known} (racer's own cars "
                        "are set by racers=N)"
                    )
                indices = robot_indices(robots, o.module)
                if indices and o.index not in indices:
                    raise ValueError(f"opponent {o.module} {o.index}: {o.module} has driver indices {indices}")


def race_xml(cfg: RaceConfig, rendered: bool = False) -> str:
    """The TORCS race file for ``cfg``: ``cfg.races`` entries of one session (practice or race). ``rendered``:
    the race manager of a rendering instance (:mod:`racer.envs.torcs.camera`): first in TORCS's menu, its
    races displayed."""
    drivers = cfg.drivers()
    session = cfg.session.capitalize()
    display = "normal" if rendered else "results only"
    races = "\n".join(
        f'    <section name="{i}"><attstr name="name" val="{session}"/></section>' for i in range(1, cfg.races + 1)
    )
    driver_sections = "\n".join(
        f'    <section name="{i}">\n      <attnum name="idx" val="{idx}"/>\n'
        f"      <attstr name=\"module\" val={quoteattr(module)}/>\n    </section>"
        for i, (module, idx) in enumerate(drivers, start=1)
    )
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="racer" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="racer"/>
    <attstr name="description" val="racer {cfg.session}"/>
    <attnum name="priority" val="{1 if rendered else 100}"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val={quoteattr(cfg.track)}/>
      <attstr name="category" val={quoteattr(cfg.category)}/>
    </section>
  </section>
  <section name="Races">
{races}
  </section>
  <section name="{session}">
    <attnum name="laps" val="{cfg.laps}"/>
    <attstr name="type" val="{cfg.session}"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="yes"/>
    <attstr name="display mode" val="{display}"/>
    <attstr name="display results" val="no"/>
    <attnum name="fuel consumption factor" val="{cfg.fuel_factor}"/>
    <attnum name="damage factor" val="{cfg.damage_factor}"/>
    <section name="Starting Grid">
      <attnum name="rows" val="1"/>
      <attnum name="distance to start" val="100"/>
      <attnum name="distance between columns" val="20"/>
      <attnum name="offset within a column" val="10"/>
      <attnum name="initial speed" unit="km/h" val="0"/>
      <attnum name="initial height" unit="m" val="0.2"/>
    </section>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="{len(drivers)}"/>
    <attstr name="focused module" val="scr_server"/>
    <attnum name="focused idx" val="{cfg.driver_index}"/>
{driver_sections}
  </section>
</params>
"""


def robot_xml(car: str) -> str:
    """The scr_server driver list: every index 0-9 drives ``car``."""
    entries = "\n".join(
        f'      <section name="{i}">\n        <attstr name="name" val="scr_server {i + 1}"/>\n'
        f'        <attstr name="team" val="racer"/>\n        <attstr name="author" val="racer"/>\n'
        f"        <attstr name=\"car name\" val={quoteattr(car)}/>\n"
        f'        <attnum name="race number" val="{i + 1}"/>\n      </section>'
        for i in range(10)
    )
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="scr_server" type="robotdef">
  <section name="Robots">
    <section name="index">
{entries}
    </section>
  </section>
</params>
"""
