"""The TORCS race file for one SCR driver.

:class:`RaceConfig` describes the race (track, car, laps, fuel and damage
factors, built-in opponents); :func:`race_xml` writes it as a TORCS race file
and :func:`robot_xml` writes the ``scr_server`` driver list that puts the car
under every index.

The race file lists ``races`` identical practice races. racer's robot answers
``meta 1`` by ending the race, so TORCS starts the next one at the grid and
waits for the client; when the list runs out TORCS exits and its owner starts
a fresh process.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

from racer.envs.torcs.paths import TorcsPaths


@dataclass
class Opponent:
    """A built-in TORCS robot on the grid, e.g. ``Opponent("inferno", 1)`` (drives car1-ow1)."""

    module: str
    index: int


@dataclass
class RaceConfig:
    """A race for one SCR driver.

    Attributes:
        track: track name, e.g. ``"corkscrew"``.
        category: track category folder: ``"road"``, ``"oval"`` or ``"dirt"``.
        car: car of the SCR driver, e.g. ``"car1-ow1"``.
        laps: laps of each race (a race ends with ``***shutdown***`` after them).
        fuel_factor: fuel consumption factor, 0 to 5 (1 = scoring conditions).
        damage_factor: damage factor, 0 to 5 (1 = scoring conditions).
        driver_index: scr_server index 0-9; the server listens on ``port``.
        opponents: built-in robots that start behind the SCR car.
        races: identical races listed in the race file; each restart uses one.
    """

    track: str = "corkscrew"
    category: str = "road"
    car: str = "car1-ow1"
    laps: int = 1
    fuel_factor: float = 1.0
    damage_factor: float = 1.0
    driver_index: int = 0
    opponents: tuple[Opponent, ...] = ()
    races: int = 200

    def __post_init__(self) -> None:
        self.opponents = tuple(self.opponents)  # a list from a config file, too

    def validate(self, paths: TorcsPaths | None = None) -> None:
        """Raise ValueError naming the bad value and the accepted ones."""
        if self.laps < 1:
            raise ValueError(f"laps={self.laps}: a race needs at least 1 lap")
        for name in ("fuel_factor", "damage_factor"):
            v = getattr(self, name)
            if not 0.0 <= v <= 5.0:
                raise ValueError(f"{name}={v}: TORCS accepts 0 to 5 (1 = scoring conditions)")
        if not 0 <= self.driver_index <= 9:
            raise ValueError(f"driver_index={self.driver_index}: scr_server has indices 0-9")
        if self.races < 1:
            raise ValueError(f"races={self.races}: the race file needs at least one race")
        if paths is not None:
            tracks = paths.datadir / "tracks" / self.category
            if not (tracks / self.track).is_dir():
                known = sorted(p.name for p in tracks.iterdir()) if tracks.is_dir() else []
                raise ValueError(f"track {self.track!r} is not in category {self.category!r}; known: {known}")
            if not (paths.datadir / "cars" / self.car).is_dir():
                known = sorted(p.name for p in (paths.datadir / "cars").iterdir())
                raise ValueError(f"car {self.car!r} is not installed; known cars: {known}")
            for o in self.opponents:
                if not (paths.overlay / "drivers" / o.module).is_dir():
                    known = sorted(p.name for p in (paths.overlay / "drivers").iterdir())
                    raise ValueError(f"opponent robot {o.module!r} is not installed; known robots: {known}")


def race_xml(cfg: RaceConfig) -> str:
    """The TORCS race file for ``cfg``: a practice session with ``cfg.races`` entries."""
    drivers = [("scr_server", cfg.driver_index)] + [(o.module, o.index) for o in cfg.opponents]
    races = "\n".join(
        f'    <section name="{i}"><attstr name="name" val="Practice"/></section>' for i in range(1, cfg.races + 1)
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
    <attstr name="description" val="racer practice"/>
    <attnum name="priority" val="100"/>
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
  <section name="Practice">
    <attnum name="laps" val="{cfg.laps}"/>
    <attstr name="type" val="practice"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="yes"/>
    <attstr name="display mode" val="results only"/>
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
