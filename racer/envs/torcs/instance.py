"""One headless TORCS process running racer's ``scr_server`` robot.

:class:`RaceConfig` describes the race; :class:`TorcsInstance` writes the race
file and a private TORCS home for it, starts ``torcs-bin -r`` without a shell
in its own process group, watches its health and stops it by its own process
group. Several instances run side by side on distinct ports; nothing is ever
stopped by name.

Restarts: our robot answers ``meta 1`` by ending the race, and the race file
lists ``races`` identical races, so TORCS starts the next one at the grid and
waits for the client. When the list runs out TORCS exits and the owner starts
a fresh process.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from racer.envs.torcs.paths import TorcsPaths, torcs_paths

SYNC = 0
"""Reply timeout meaning: the server waits for every reply (no stale ticks)."""
LEAGUE_TIMEOUT_US = 10_000
"""The standard server's reply timeout, 10 ms of wall time."""


class PortBusy(RuntimeError):
    """The UDP port an instance needs is held by another process."""


class TorcsCrashed(RuntimeError):
    """The TORCS process exited or stopped answering; the message carries its log tail."""


@dataclass(frozen=True)
class Opponent:
    """A built-in TORCS robot on the grid, e.g. ``Opponent("inferno", 1)`` (drives car1-ow1)."""

    module: str
    index: int


@dataclass(frozen=True)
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


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Have the kernel send SIGTERM to TORCS when the process that started it dies."""
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _stop_group(proc: subprocess.Popen, grace: float = 2.0) -> None:
    """SIGTERM the process group led by ``proc``, SIGKILL after ``grace`` s, and reap it."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        except ProcessLookupError:
            pass
    proc.wait()


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """True when a UDP socket can bind ``host:port`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


@dataclass
class TorcsInstance:
    """A headless TORCS process serving one SCR driver on ``port``.

    Args:
        race: the race to run.
        port: UDP port of the SCR driver (the robot's index-0 port is set so
            that ``race.driver_index`` lands on it).
        timeout_us: the server's reply timeout in microseconds of wall time;
            :data:`SYNC` (0) waits for every reply, :data:`LEAGUE_TIMEOUT_US`
            is the standard 10 ms.
        bind: address the server binds (loopback by default).
        workdir: folder for the race file, TORCS home and log; a temporary
            folder (removed by :meth:`close`) when None.
        extra_fields: append x, y, roll, pitch, yaw, speedGlobalX and
            speedGlobalY to every sensor message (for tests and telemetry).
    """

    race: RaceConfig = field(default_factory=RaceConfig)
    port: int = 3001
    timeout_us: int = SYNC
    bind: str = "127.0.0.1"
    workdir: Path | None = None
    extra_fields: bool = False
    paths: TorcsPaths = field(default_factory=torcs_paths)

    def __post_init__(self) -> None:
        self.paths.check()
        self.race.validate(self.paths)
        self._own_workdir = self.workdir is None
        self.workdir = Path(self.workdir or tempfile.mkdtemp(prefix=f"racer-torcs-{self.port}-"))
        self._proc: subprocess.Popen | None = None
        self._log = None
        self.starts = 0

    # -- files ---------------------------------------------------------------

    @property
    def log_path(self) -> Path:
        return self.workdir / "torcs.log"

    def _write_files(self) -> Path:
        home = self.workdir / "home"
        local = home / ".torcs"
        (local / "config").mkdir(parents=True, exist_ok=True)
        (local / "drivers" / "scr_server").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(self.paths.datadir / "config" / "raceengine.xml", local / "config" / "raceengine.xml")
        (local / "drivers" / "scr_server" / "scr_server.xml").write_text(robot_xml(self.race.car))
        race_file = self.workdir / "racer.xml"
        race_file.write_text(race_xml(self.race))
        return race_file

    # -- process -------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def start(self) -> None:
        """Start TORCS; returns once the process runs (the robot then waits for a client)."""
        if self.running:
            return
        if not port_is_free(self.port, self.bind):
            raise PortBusy(
                f"UDP port {self.port} on {self.bind} is already in use (another TORCS instance or SCR program?). "
                "Stop that process or choose another port, e.g. TorcsEnv(port=3002)."
            )
        race_file = self._write_files()
        env = dict(os.environ)
        env.update(
            HOME=str(self.workdir / "home"),
            LD_LIBRARY_PATH=str(self.paths.libdir / "lib"),
            RACER_SCR_PORT=str(self.port - self.race.driver_index),
            RACER_SCR_TIMEOUT_US=str(int(self.timeout_us)),
            RACER_SCR_BIND=self.bind,
            RACER_SCR_EXTRA_FIELDS="1" if self.extra_fields else "0",
        )
        local = self.workdir / "home" / ".torcs"
        argv = [
            str(self.paths.binary),
            "-l", str(local),
            "-L", str(self.paths.overlay),
            "-D", str(self.paths.datadir),
            "-r", str(race_file),
        ]  # fmt: skip
        self._log = open(self.log_path, "ab")
        self._proc = subprocess.Popen(
            argv,
            cwd=self.paths.datadir,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group, stopped as a group
            preexec_fn=_die_with_parent,
        )
        self._finalizer = weakref.finalize(self, _stop_group, self._proc)
        self.starts += 1

    def check_health(self) -> None:
        """Raise :class:`TorcsCrashed` (with the log tail) when the process has exited."""
        if self._proc is None:
            raise TorcsCrashed("TORCS was never started; call start() first")
        code = self._proc.poll()
        if code is not None:
            tail = self.log_tail()
            if "cannot bind" in tail:
                raise PortBusy(f"scr_server could not bind UDP port {self.port}: {tail.strip().splitlines()[-1]}")
            raise TorcsCrashed(f"TORCS (pid {self._proc.pid}) exited with code {code}; log {self.log_path}:\n{tail}")

    def log_tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def stop(self, grace: float = 2.0) -> None:
        """Stop the process group this instance started (SIGTERM, then SIGKILL after ``grace`` s)."""
        proc, self._proc = self._proc, None
        if proc is not None:
            self._finalizer.detach()
            _stop_group(proc, grace)
        if self._log is not None:
            self._log.close()
            self._log = None

    def restart_process(self) -> None:
        """Stop and start again (after a crash, or when the race file's races ran out)."""
        self.stop()
        deadline = time.monotonic() + 2.0
        while not port_is_free(self.port, self.bind) and time.monotonic() < deadline:
            time.sleep(0.01)
        self.start()

    def close(self) -> None:
        """Stop TORCS and remove the temporary work folder (kept when given by the caller)."""
        self.stop()
        if self._own_workdir and self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> TorcsInstance:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
