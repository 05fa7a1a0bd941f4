"""Rendered camera frames from Debian's stock TORCS, one for every SCR tick.

A console race (``torcs-bin -r``) renders nothing, so a rendering instance runs TORCS's own windowed race
under a private X server (Xvfb, with Mesa's software OpenGL) and starts it through the menus: its private
TORCS home lists racer's race first among the race managers and four presses of Return (splash, "Race",
racer's race, "New Race") start it. racer's robot then renders the scene of every tick itself and writes it
into a shared frame file before it sends the tick's sensor message (``native/scr_server/camera.h``); the
race runs unpaced, its physics stepping as a console race's does.

    camera = CameraConfig(width=160, height=120, view="chase", depth=True)
    frames = FrameFile.create(camera)          # the robot maps frames.path (RACER_SCR_FRAMES)
    rgb, depth = frames.read(seq)              # tick seq's frame: uint8 [H, W, 3], float32 [H, W, 1] or None

:class:`VirtualDisplay` is the X server (one per instance, its own display number, stopped by its PID);
:func:`write_gui_home` writes the TORCS home's files; :class:`MenuKeys` presses Return on the display while
an instance waits for its race (between races TORCS shows the results until a key is pressed).
"""

from __future__ import annotations

import mmap
import os
import re
import select
import shutil
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from racer.envs.torcs.processes import OwnProcess, die_with_parent, stop_group, sweep_orphans

#: The programs a rendering instance runs, each with its Debian package (scripts/setup.sh installs them).
RENDER_PROGRAMS = {"Xvfb": "xvfb", "xdotool": "xdotool"}


@dataclass(frozen=True)
class View:
    """One of TORCS's scene cameras: ``head`` is its list (F2, F3, ...), ``camera`` its place in the list;
    ``fovy`` its vertical field of view (deg, TORCS's default for it); ``settle`` renders before a race's first
    frame let a view that follows the car's heading smoothly (10 % of the way a render) turn from its start
    towards the car (60: within 0.2 % of the turn)."""

    head: int
    camera: int
    text: str
    fovy: float
    settle: int = 0


#: The views a rendering instance can show, by name (TORCS's F2 and F3 camera lists).
VIEWS = {
    "chase": View(0, 0, "behind the car, 6 m back and 2 m up, turning after it smoothly", 40.0, 60),
    "chase_far": View(0, 1, "behind the car, 10 m back, turning after it smoothly", 40.0, 60),
    "bonnet": View(0, 2, "on the bonnet, fixed to the car; the car's nose in view", 67.5),
    "cockpit": View(0, 3, "the driver's eyes, moving with the car", 67.5),
    "road": View(0, 4, "the bonnet view without the car: road and scenery only", 67.5),
    "chase_high": View(1, 0, "behind the car, 20 m back, turning after it smoothly", 40.0, 60),
}

MIN_SIZE, MAX_SIZE = 16, 1024  # pixels, either side of a frame


@dataclass
class CameraConfig:
    """What a rendering instance renders.

    Attributes:
        width, height: pixels of each frame (the TORCS window's size).
        view: a name of :data:`VIEWS`.
        depth: also read the depth buffer: ``("camera", "depth")``, float32 window depth in [0, 1] (0 at the
            near plane, growing with distance, not linearly).
    """

    width: int = 160
    height: int = 120
    view: str = "chase"
    depth: bool = False

    @classmethod
    def from_dict(cls, values: dict) -> CameraConfig:
        """The camera of a config node's values (``env.camera={width:64,height:64}``), checked by
        :meth:`validate`; an unknown key is a ValueError naming the known ones."""
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"env.camera: unknown setting(s) {unknown}; known: {known}")
        camera = cls(**values)
        camera.validate()
        return camera

    def validate(self) -> None:
        """Raise ValueError naming a bad value and the accepted ones."""
        for name in ("width", "height"):
            v = getattr(self, name)
            if not isinstance(v, int) or not MIN_SIZE <= v <= MAX_SIZE:
                raise ValueError(f"env.camera.{name}={v!r}: give whole pixels from {MIN_SIZE} to {MAX_SIZE}")
        if self.view not in VIEWS:
            raise ValueError(f"env.camera.view={self.view!r}: use one of {sorted(VIEWS)}")

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of a frame."""
        return (self.height, self.width)


def missing_programs() -> list[str]:
    """The programs a rendering instance runs that are not on PATH, each with its Debian package."""
    return [f"{program} (Debian package {package})" for program, package in RENDER_PROGRAMS.items()
            if shutil.which(program) is None]  # fmt: skip


class DisplayFailed(RuntimeError):
    """A rendering instance's X server did not start; the message carries its log."""


class FrameMismatch(RuntimeError):
    """The frame file holds no whole frame of the tick asked for: the robot wrote another tick there (or none)."""


_MAGIC, _VERSION = b"RACERCAM", 1
_HEADER, _SLOT_HEADER = 64, 64
SLOTS = 4  # frames the file holds: the last few ticks' (a reader a tick late still finds its own)
FRAMES_DIR = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(tempfile.gettempdir())
FRAMES_PREFIX = "racer-frames-"  # the frame files' names: racer-frames-PID-RANDOM


def _round64(n: int) -> int:
    return (n + 63) // 64 * 64


def _slot_layout(camera: CameraConfig) -> tuple[int, int]:
    """Bytes from a slot's start to its depth, and of a whole slot (camera.h's layout)."""
    h, w = camera.shape
    depth_at = _SLOT_HEADER + _round64(h * w * 3)
    return depth_at, depth_at + (_round64(h * w * 4) if camera.depth else 0)


class FrameFile:
    """The shared frame file of one rendering instance (layout: ``native/scr_server/camera.h``).

    Made by :meth:`create` (in ``/dev/shm``, named for this process, removed by :meth:`close`); the robot
    writes tick ``k`` (1 = a race's first) into slot ``k % SLOTS``.
    """

    def __init__(self, path: Path, camera: CameraConfig, slots: int = SLOTS) -> None:
        self.path, self.camera, self.slots = Path(path), camera, slots
        h, w = camera.shape
        self._rgb_bytes = h * w * 3
        self._depth_at, self._slot = _slot_layout(camera)
        fd = os.open(self.path, os.O_RDWR)
        try:
            self._map = mmap.mmap(fd, _HEADER + self._slot * slots)
        finally:
            os.close(fd)
        self._bytes = np.frombuffer(self._map, np.uint8)

    @classmethod
    def create(cls, camera: CameraConfig, folder: Path = FRAMES_DIR, slots: int = SLOTS) -> FrameFile:
        """A new frame file for ``camera`` with its header written; the pixels are zero until the robot writes."""
        camera.validate()
        fd, name = tempfile.mkstemp(prefix=f"{FRAMES_PREFIX}{os.getpid()}-", dir=folder)
        settle = VIEWS[camera.view].settle
        header = _MAGIC + struct.pack("<6I", _VERSION, camera.width, camera.height, int(camera.depth), slots, settle)
        with os.fdopen(fd, "wb") as f:
            f.write(header.ljust(_HEADER, b"\0"))
            f.truncate(_HEADER + _slot_layout(camera)[1] * slots)
        return cls(Path(name), camera, slots)

    def read(self, seq: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Tick ``seq``'s frame, top row first: RGB uint8 ``[H, W, 3]`` and, with depth, float32 ``[H, W, 1]``
        (None without). Raises :class:`FrameMismatch` when the slot does not hold a whole frame of that tick."""
        at = _HEADER + self._slot * (seq % self.slots)
        end = struct.unpack_from("<Q", self._map, at + 8)[0]
        h, w = self.camera.shape
        rgb = self._bytes[at + _SLOT_HEADER : at + _SLOT_HEADER + self._rgb_bytes].reshape(h, w, 3)[::-1].copy()
        depth = None
        if self.camera.depth:
            raw = self._bytes[at + self._depth_at : at + self._depth_at + h * w * 4]
            depth = raw.view(np.float32).reshape(h, w, 1)[::-1].copy()
        begin = struct.unpack_from("<Q", self._map, at)[0]
        if not begin == end == seq:
            raise FrameMismatch(
                f"the frame file {self.path} holds tick {end} (begun {begin}) where tick {seq}'s frame belongs: the "
                "robot and the client disagree on the tick (a lost message, or a robot built without frames); "
                "the observation would show another instant, so the step stops here"
            )
        return rgb, depth

    def time(self, seq: int) -> float:
        """s, the race clock of the frame in tick ``seq``'s slot (as the robot wrote it)."""
        return struct.unpack_from("<d", self._map, _HEADER + self._slot * (seq % self.slots) + 16)[0]

    def close(self) -> None:
        """Unmap and remove the file."""
        if self._map is not None:
            self._bytes = None
            self._map.close()
            self._map = None
            self.path.unlink(missing_ok=True)


def sweep_stale_frame_files(folder: Path = FRAMES_DIR) -> list[Path]:
    """Remove the frame files whose creating process is gone (a run killed by SIGKILL leaves its own)."""
    return sweep_orphans(folder.glob(f"{FRAMES_PREFIX}*"), lambda path: int(path.name[len(FRAMES_PREFIX):].split("-")[0]),
                         lambda path: path.unlink(missing_ok=True))  # fmt: skip


class VirtualDisplay(OwnProcess):
    """A private X server (Xvfb) of one screen ``width`` x ``height``, on a display number it picks itself.

    :meth:`start` returns once the server accepts clients; :meth:`stop` ends it by its own process group (and
    the kernel ends it when the process that started it dies).
    """

    START_TIMEOUT = 10.0  # s

    def __init__(self, width: int, height: int, log: Path) -> None:
        self.width, self.height, self.log = width, height, Path(log)
        self._proc: subprocess.Popen | None = None
        self.display: str | None = None

    def start(self) -> str:
        """Start Xvfb; returns its display name (``":N"``)."""
        if self.running:
            return self.display
        read, write = os.pipe()
        argv = ["Xvfb", "-displayfd", str(write), "-screen", "0", f"{self.width}x{self.height}x24",
                "-nolisten", "tcp", "-noreset"]  # fmt: skip
        with open(self.log, "ab") as log:
            self._proc = subprocess.Popen(argv, pass_fds=(write,), stdin=subprocess.DEVNULL, stdout=log,
                                          stderr=subprocess.STDOUT, start_new_session=True,
                                          preexec_fn=die_with_parent)  # fmt: skip
        os.close(write)
        number = b""
        deadline = time.monotonic() + self.START_TIMEOUT
        try:
            while not number.endswith(b"\n") and time.monotonic() < deadline:
                ready, _, _ = select.select([read], [], [], 0.1)
                if ready:
                    chunk = os.read(read, 16)
                    if not chunk:
                        break
                    number += chunk
                elif self._proc.poll() is not None:
                    break
        finally:
            os.close(read)
        if not number.strip().isdigit():
            self.stop()
            tail = self.log.read_text(errors="replace")[-1500:] if self.log.exists() else ""
            raise DisplayFailed(f"Xvfb did not start within {self.START_TIMEOUT:.0f} s (log {self.log}); check that "
                                f"`Xvfb -displayfd 1` runs on this machine:\n{tail}")  # fmt: skip
        self.display = f":{int(number)}"
        return self.display

    def stop(self) -> None:
        """End the server's process group (SIGTERM, SIGKILL after 2 s)."""
        proc, self._proc = self._proc, None
        if proc is not None:
            stop_group(proc)
        self.display = None


class MenuKeys:
    """Presses Return on ``display`` (xdotool), at most once every ``interval`` s: each press takes TORCS one
    screen on towards racer's race (splash, "Race", racer's race, "New Race", and the results between races);
    on the race's own screen Return does nothing."""

    interval = 0.4  # s

    def __init__(self, display: str) -> None:
        self.env = dict(os.environ, DISPLAY=display)
        self._last = 0.0
        # no window manager: the keyboard follows the pointer, which rests inside TORCS's window at (0, 0)
        self._xdotool("mousemove", "5", "5")

    def _xdotool(self, *args: str) -> None:
        subprocess.run(["xdotool", *args], env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=5.0, check=False)  # fmt: skip

    def press(self) -> None:
        now = time.monotonic()
        if now - self._last >= self.interval:
            self._last = now
            self._xdotool("key", "Return")


#: The files of a TORCS home that TORCS's own setup (``setup_linux.sh``) copies from the data folder.
_HOME_FILES = ("config/graph.xml", "config/raceengine.xml", "config/screen.xml", "config/sound.xml",
               "config/style.xsl", "drivers/human/car.xml", "drivers/human/human.xml",
               "drivers/human/preferences.xml")  # fmt: skip
#: The race manager file that racer's race replaces in the home (TORCS lists only the data folder's names).
RACE_MANAGER = "config/raceman/practice.xml"


def _set_attributes(text: str, section: str, values: dict[str, str]) -> str:
    """``text`` (a TORCS params file) with the named attributes of its first ``section`` section replaced."""
    start = text.index(f'<section name="{section}">')
    end = text.index("</section>", start)
    body = text[start:end]
    for name, value in values.items():
        body, n = re.subn(rf'(<att(?:num|str) name="{name}"[^>]*\bval=")[^"]*(")', rf"\g<1>{value}\g<2>", body)
        if n != 1:
            raise ValueError(f"TORCS's {section} section has no single {name!r} attribute")
    return text[:start] + body + text[end:]


def write_gui_home(datadir: Path, local: Path, race_text: str, camera: CameraConfig, driver: str) -> None:
    """Write the TORCS home ``local`` of a rendering instance: TORCS's default files, a ``width`` x ``height``
    window, sound off, racer's race first among the race managers (as ``practice.xml``), and a display of
    ``driver``'s car from ``camera.view`` with no board, counter, map or mirror over the scene and no tyre
    smoke (its colours are random draws: frames would differ between two runs of one race)."""
    for name in (*_HOME_FILES, *(f"config/raceman/{p.name}" for p in (datadir / "config" / "raceman").glob("*.xml"))):
        (local / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(datadir / name, local / name)
    for p in (datadir / "config" / "raceman").glob("*.xml"):
        (local / "results" / p.stem).mkdir(parents=True, exist_ok=True)
    screen = local / "config" / "screen.xml"
    screen.write_text(_set_attributes(screen.read_text(), "Screen Properties",
                                      {"x": str(camera.width), "y": str(camera.height), "fullscreen": "no"}))  # fmt: skip
    sound = local / "config" / "sound.xml"
    text = _set_attributes(sound.read_text(), "Sound Settings", {"state": "disabled"})
    sound.write_text(_set_attributes(text, "Menu Music", {"enable": "disabled"}))
    view = VIEWS[camera.view]
    screen_0 = "\n".join(
        f'      <{kind} name="{name}" val="{value}"/>'
        for kind, name, value in (
            ("attstr", "current driver", driver), ("attnum", "camera", view.camera),
            ("attnum", "camera head list", view.head), ("attnum", "driver board", 0),
            ("attnum", "driver counter", 0), ("attnum", "leader board", 0), ("attnum", "debug info", 0),
            ("attnum", "G graph", 0), ("attnum", "arcade", 0), ("attnum", "enable mirror", 0),
            ("attnum", "map mode", 0),
        )
    )  # fmt: skip
    graph = local / "config" / "graph.xml"
    text = _set_attributes(graph.read_text(), "Graphic", {"smoke value": "0"})  # smoke draws random colours
    marker = '<section name="Display Mode">'  # TORCS reads screen 0 inside the file's own section (a second crashes it)
    graph.write_text(text.replace(marker, f'{marker}\n    <section name="0">\n{screen_0}\n    </section>', 1))
    (local / RACE_MANAGER).write_text(race_text)
