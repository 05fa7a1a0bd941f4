"""One headless TORCS process running racer's ``scr_server`` robot.

:class:`TorcsInstance` writes the race file (:mod:`racer.envs.torcs.race_file`)
and a private TORCS home for it, starts ``torcs-bin -r`` without a shell in its
own process group, watches its health, reads its log and stops it by its own
process group. Several instances run side by side on distinct ports; nothing
is ever stopped by name.

Restarts: the race file lists ``RaceConfig.races`` identical races, one used
by each restart; when the list runs out TORCS exits and
:meth:`TorcsInstance.restart_process` starts a fresh process.

Rendering instances (``camera=CameraConfig(...)``, :mod:`racer.envs.torcs.camera`) run TORCS's windowed race
under their own Xvfb instead, started through the menus; the robot writes every tick's frame into the
instance's :attr:`TorcsInstance.frames`. While the lane waits for a race it calls :meth:`TorcsInstance.nudge`,
which presses Return on the display (through the menus at the start, past the results between races).
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import tempfile
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

from racer.envs.torcs.camera import (
    CameraConfig, FrameFile, MenuKeys, VirtualDisplay, missing_programs, sweep_stale_frame_files, write_gui_home,
)  # fmt: skip
from racer.envs.torcs.processes import OwnProcess, die_with_parent, stop_group, sweep_orphans
from racer.envs.torcs.paths import SETUP_HINT, TorcsNotInstalled, TorcsPaths, torcs_paths
from racer.envs.torcs.race_file import RaceConfig, race_xml, robot_xml

SYNC = 0
"""Reply timeout meaning: the server waits for every reply (no stale ticks)."""
RACE_LOAD_S = 10.0
"""s a console race takes at most to load its track and cars and wait for the client."""
RENDERED_RACE_LOAD_S = 40.0
"""s a rendering instance takes at most from its start (menus, track and car models) to the race."""
LEAGUE_TIMEOUT_US = 10_000
"""The standard server's reply timeout, 10 ms of wall time."""


@dataclass(frozen=True)
class Standing:
    """One car's place when a race ended, as racer's robot logged it (built-in robots included).

    Attributes:
        position: 1-based race position. module, index: the driver (``scr_server`` for racer's cars).
        laps: TORCS's lap counter (laps started: 1 on the first lap). damage: damage points.
        best_lap: s, the best lap (0 before one). finished: the car had taken the flag. name: the driver's name.
        time: s, the race's clock when it ended (the same for every car of the race).
    """

    position: int
    module: str
    index: int
    laps: int
    damage: int
    best_lap: float
    finished: bool
    name: str
    time: float


class PortBusy(RuntimeError):
    """The UDP port an instance needs is held by another process."""


class TorcsCrashed(RuntimeError):
    """The TORCS process exited or stopped answering; the message carries its log tail."""


WORKDIR_PREFIX = "racer-torcs-"  # the temporary work folders' names: racer-torcs-PORT-RANDOM
OWNER_FILE = "owner.pid"  # in each: the PID of the process that made it


def sweep_stale_workdirs(root: Path | None = None) -> list[Path]:
    """Remove the temporary work folders (under ``root``, default the system's temporary folder) whose owner
    process is gone: a run killed by SIGKILL cannot remove its own. Folders without an owner file (being made
    now, or not racer's) stay. Returns the removed folders."""
    return sweep_orphans(Path(root or tempfile.gettempdir()).glob(f"{WORKDIR_PREFIX}*"),
                         lambda folder: int((folder / OWNER_FILE).read_text()),
                         lambda folder: shutil.rmtree(folder, ignore_errors=True))  # fmt: skip


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """True when a UDP socket can bind ``host:port`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


FIRST_PORT = 1024  # the lowest UDP port an instance takes: those under it are the system's (root only)


def check_port(port: int, racers: int = 1) -> None:
    """Raise ValueError naming ``port`` and the valid range when an instance whose ``racers`` cars listen on
    ``port .. port + racers - 1`` cannot use it."""
    last = 65535 - racers + 1
    if not isinstance(port, int) or not FIRST_PORT <= port <= last:
        cars = f" (its {racers} cars take ports port .. port + {racers - 1})" if racers > 1 else ""
        raise ValueError(
            f"port {port} is out of range: an instance needs a UDP port from {FIRST_PORT} to {last}{cars}; "
            f"set one with {PORT_SETTINGS}"
        )


#: Where a user sets the port, for the hints.
PORT_SETTINGS = "env.port=P in racer.train and racer.evaluate, port=P in racer.tune"


def _free_port_hint(port: int, host: str) -> str:
    """Where to set another port, and the next one above ``port`` that is free now (when one is near)."""
    free = next((p for p in range(port + 1, min(port + 200, 65536)) if port_is_free(p, host)), None)
    return f" ({PORT_SETTINGS}; P={free} is free now)" if free else f" ({PORT_SETTINGS})"


#: The line racer's robot writes to the log when a race loads its track (native/scr_server).
_TRACK_LINE = re.compile(r"^scr_server \d+: track \S+ length ([0-9.]+) m", re.MULTILINE)
#: The standings racer's robot writes to the log when a race ends: a header, then one line per car.
_STANDINGS_LINE = re.compile(r"^scr_server: standings of (\d+) cars at (-?[0-9.]+) s", re.MULTILINE)
_CAR_LINE = re.compile(
    r"^scr_server: car pos (\d+) module (\S+) index (\d+) laps (\d+) damage (-?\d+) best ([0-9.]+) "
    r"finished ([01]) name (.*)$", re.MULTILINE
)
#: The robot's count of datagrams it ignored because they came from another sender than its client.
_RACE_OR_IGNORED = re.compile(
    rb"^scr_server (?P<index>\d+): (?:track \S+ length|ignored (?P<count>\d+) datagram)", re.MULTILINE
)


@dataclass
class TorcsInstance(OwnProcess):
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
        extra_fields: append x, y (m), roll, pitch, yaw (rad), speedGlobalX and
            speedGlobalY (m/s) to every sensor message, as some standard server
            builds do (for tests and telemetry).
        client: (address, port) of the only client the robot obeys (its
            socket's own address), or a list of them, one for each of the
            race's racer cars in index order; None lets the first client to
            identify be the one (another may take over after 5 s of its silence).
        camera: render every tick (a rendering instance, one of racer's cars
            alone in its race); None: the console race.
    """

    race: RaceConfig = field(default_factory=RaceConfig)
    port: int = 3001
    timeout_us: int = SYNC
    bind: str = "127.0.0.1"
    workdir: Path | None = None
    extra_fields: bool = False
    client: tuple[str, int] | list[tuple[str, int]] | None = None
    camera: CameraConfig | None = None
    paths: TorcsPaths = field(default_factory=torcs_paths)

    def __post_init__(self) -> None:
        check_port(self.port, self.race.racers)
        self.paths.check()
        self.race.validate(self.paths)
        if self.camera is not None:
            self.camera.validate()
            if self.race.racers > 1:
                raise ValueError(f"race.racers={self.race.racers} with env.camera: a rendering instance shows one "
                                 "car's view; race one of racer's cars (with opponents) per instance")  # fmt: skip
            missing = missing_programs()
            if missing:
                raise TorcsNotInstalled(f"env.camera needs {', '.join(missing)}; {SETUP_HINT}")
        self.frames: FrameFile | None = None
        self._display: VirtualDisplay | None = None
        self._keys: MenuKeys | None = None
        self._own_workdir = self.workdir is None
        if self._own_workdir:
            sweep_stale_workdirs()
            self.workdir = Path(tempfile.mkdtemp(prefix=f"{WORKDIR_PREFIX}{self.port}-"))
            (self.workdir / OWNER_FILE).write_text(str(os.getpid()))
        self.workdir = Path(self.workdir)
        self._proc: subprocess.Popen | None = None
        self._log = None
        self.starts = 0

    # -- files ---------------------------------------------------------------

    @property
    def log_path(self) -> Path:
        return self.workdir / "torcs.log"

    @property
    def renders(self) -> bool:
        """True for a rendering instance (``camera`` given): its races come up through the menus, slower."""
        return self.camera is not None

    @property
    def race_load_s(self) -> float:
        """s a race takes at most to come up for its client (a rendering instance's are longer)."""
        return RENDERED_RACE_LOAD_S if self.renders else RACE_LOAD_S

    def _write_files(self) -> Path | None:
        """The TORCS home's files; returns the race file of a console race (None: a rendering instance's race
        is the home's first race manager)."""
        home = self.workdir / "home"
        local = home / ".torcs"
        (local / "config").mkdir(parents=True, exist_ok=True)
        (local / "drivers" / "scr_server").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(self.paths.datadir / "config" / "raceengine.xml", local / "config" / "raceengine.xml")
        (local / "drivers" / "scr_server" / "scr_server.xml").write_text(robot_xml(self.race.car))
        if self.camera is not None:
            driver = f"scr_server {self.race.driver_index + 1}"
            write_gui_home(self.paths.datadir, local, race_xml(self.race, rendered=True), self.camera, driver)
            return None
        race_file = self.workdir / "racer.xml"
        race_file.write_text(race_xml(self.race))
        return race_file

    # -- process -------------------------------------------------------------

    def start(self) -> None:
        """Start TORCS; returns once the process runs (the robot then waits for a client)."""
        if self.running:
            return
        for port in range(self.port, self.port + self.race.racers):  # one for each of racer's cars
            if not port_is_free(port, self.bind):
                raise PortBusy(
                    f"UDP port {port} on {self.bind} is already in use (another TORCS instance or SCR program?). "
                    f"Stop that process or choose another port{_free_port_hint(self.port, self.bind)}."
                )
        race_file = self._write_files()
        env = dict(os.environ)
        if self.camera is not None:
            env.update(self._start_display())
        env.update(
            HOME=str(self.workdir / "home"),
            LD_LIBRARY_PATH=str(self.paths.libdir / "lib"),
            RACER_SCR_PORT=str(self.port - self.race.driver_index),
            RACER_SCR_TIMEOUT_US=str(int(self.timeout_us)),
            RACER_SCR_BIND=self.bind,
            RACER_SCR_EXTRA_FIELDS="1" if self.extra_fields else "0",
            RACER_SCR_CLIENT=self._client_setting(),
        )
        local = self.workdir / "home" / ".torcs"
        argv = [
            str(self.paths.binary),
            "-l", str(local),
            "-L", str(self.paths.overlay),
            "-D", str(self.paths.datadir),
        ]  # fmt: skip
        if race_file is not None:
            argv += ["-r", str(race_file)]
        self._log = open(self.log_path, "ab")
        self._proc = subprocess.Popen(
            argv,
            cwd=self.paths.datadir,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group, stopped as a group
            preexec_fn=die_with_parent,
        )
        self._finalizer = weakref.finalize(self, stop_group, self._proc)
        self.starts += 1

    def _start_display(self) -> dict[str, str]:
        """Start this instance's X server (and make its frame file, once); the environment TORCS needs."""
        if self.frames is None:
            sweep_stale_frame_files()
            self.frames = FrameFile.create(self.camera)
        if self._display is not None:  # the last process's, when TORCS died alone
            self._display.stop()
        self._display = VirtualDisplay(self.camera.width, self.camera.height, self.workdir / "xvfb.log")
        display = self._display.start()
        self._keys = MenuKeys(display)
        return {"DISPLAY": display, "RACER_SCR_FRAMES": str(self.frames.path)}

    def nudge(self) -> None:
        """While a client waits for the race: a rendering instance presses Return (menus, results between
        races; at most every :attr:`MenuKeys.interval` s); a console instance has nothing to do."""
        if self._keys is not None:
            self._keys.press()

    def _client_setting(self) -> str:
        """RACER_SCR_CLIENT: ``ADDRESS:PORT`` for every index, or one entry per index 0-9 (empty: not pinned)."""
        if not self.client:
            return ""
        if isinstance(self.client, tuple):
            return f"{self.client[0]}:{self.client[1]}"
        entries = [""] * 10
        for k, (host, port) in enumerate(self.client):
            entries[self.race.driver_index + k] = f"{host}:{port}"
        return ",".join(entries)

    def check_health(self) -> None:
        """Raise :class:`TorcsCrashed` (with the log tail) when the process has exited."""
        if self._proc is None:
            raise TorcsCrashed("TORCS was never started; call start() first")
        if self._display is not None and not self._display.running:
            raise TorcsCrashed(f"the X server of this rendering instance exited; its log {self._display.log}:\n"
                               + self._display.log.read_text(errors="replace")[-1500:])  # fmt: skip
        code = self._proc.poll()
        if code is not None:
            tail = self.log_tail()
            if "cannot bind" in tail:
                raise PortBusy(
                    f"scr_server could not bind UDP port {self.port}: {tail.strip().splitlines()[-1]}; choose another "
                    f"port{_free_port_hint(self.port, self.bind)}"
                )
            raise TorcsCrashed(f"TORCS (pid {self._proc.pid}) exited with code {code}; log {self.log_path}:\n{tail}")

    def ignored_datagrams(self) -> int:
        """Datagrams racer's robot ignored because another sender than its identified client sent them, over
        every race of every process this instance started. Each race loads the robot afresh, so its count
        starts again at 0; it logs the count at 1, 2, 4, ..., at most a second late in between, and when the
        race ends: the sum over each car's races of the last count logged."""
        try:
            data = self.log_path.read_bytes()
        except FileNotFoundError:
            return 0
        total, last = 0, {}  # last: car index -> its latest count in the race it runs
        for line in _RACE_OR_IGNORED.finditer(data):
            index = int(line["index"])
            if line["count"] is None:  # the car's next race loaded its track: its count starts again
                total += last.pop(index, 0)
            else:
                last[index] = int(line["count"])
        return total + sum(last.values())

    def track_length(self) -> float:
        """The track's centre-line length in m, as racer's robot reported it in the log when the race loaded."""
        try:
            text = self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            text = ""
        found = _TRACK_LINE.findall(text)
        if not found:
            raise TorcsCrashed(
                f"TORCS's log {self.log_path} has no 'scr_server N: track NAME length L m' line: the robot did not "
                "load a track (or an old build runs); rebuild it with native/build.sh. Log tail:\n" + self.log_tail()
            )
        return float(found[-1])

    def standings(self) -> list[Standing]:
        """Every car's standing when the last race in the log ended, in position order (empty before a race
        ended)."""
        try:
            text = self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return []
        headers = list(_STANDINGS_LINE.finditer(text))
        if not headers:
            return []
        block = text[headers[-1].end():]
        cars = [
            Standing(int(p), m, int(i), int(lp), int(dm), float(b), f == "1", n.strip(), float(headers[-1].group(2)))
            for p, m, i, lp, dm, b, f, n in _CAR_LINE.findall(block)[: int(headers[-1].group(1))]
        ]
        return sorted(cars, key=lambda c: c.position)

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
            stop_group(proc, grace)
        if self._display is not None:
            self._display.stop()
            self._display = self._keys = None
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
        """Stop TORCS, remove the frame file and the temporary work folder (kept when given by the caller)."""
        self.stop()
        if self.frames is not None:
            self.frames.close()
            self.frames = None
        if self._own_workdir and self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def __enter__(self) -> TorcsInstance:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
