"""Where TORCS and racer's robot overlay live, with errors that say how to fix a gap.

Overrides (environment variables):
    RACER_TORCS_BIN       the torcs-bin executable (default: Debian's)
    RACER_TORCS_DATA      TORCS's data folder (default: /usr/share/games/torcs)
    RACER_TORCS_OVERLAY   the overlay built by ``native/build.sh``
                          (default: <repository>/build/torcs)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

DEBIAN_LIBDIR = Path("/usr/lib/x86_64-linux-gnu/torcs")
DEBIAN_DATADIR = Path("/usr/share/games/torcs")
REPO_ROOT = Path(__file__).resolve().parents[3]
SETUP_HINT = "run `bash scripts/setup.sh` from the racer checkout (installs TORCS and builds scr_server)"


class TorcsNotInstalled(RuntimeError):
    """TORCS, its data or racer's scr_server robot is missing."""


@dataclass(frozen=True)
class TorcsPaths:
    """Resolved locations of one TORCS installation.

    Attributes:
        binary: the ``torcs-bin`` executable.
        libdir: TORCS's library folder (holds ``lib/`` with libtgf.so and friends).
        datadir: TORCS's data folder (cars, tracks, config).
        overlay: racer's library overlay, passed to torcs-bin as ``-L``; its
            ``drivers/scr_server/scr_server.so`` is our robot.
    """

    binary: Path
    libdir: Path
    datadir: Path
    overlay: Path

    @property
    def robot(self) -> Path:
        return self.overlay / "drivers" / "scr_server" / "scr_server.so"

    def problems(self) -> list[str]:
        """What is missing, each with the fix; empty when everything is in place."""
        out = []
        if not self.binary.is_file():
            out.append(f"TORCS is not installed: {self.binary} is missing; {SETUP_HINT}")
        if not (self.datadir / "tracks").is_dir():
            out.append(f"TORCS data (torcs-data) is missing: no {self.datadir / 'tracks'}; {SETUP_HINT}")
        if not self.robot.is_file():
            out.append(f"racer's scr_server robot is not built: {self.robot} is missing; {SETUP_HINT}")
        return out

    def check(self) -> TorcsPaths:
        """Raise :class:`TorcsNotInstalled` listing every missing part, else return self."""
        problems = self.problems()
        if problems:
            raise TorcsNotInstalled("; ".join(problems))
        return self


def torcs_paths() -> TorcsPaths:
    """The locations in use, from the environment or the defaults (not checked)."""
    binary = Path(os.environ.get("RACER_TORCS_BIN", DEBIAN_LIBDIR / "torcs-bin"))
    return TorcsPaths(
        binary=binary,
        libdir=binary.parent,
        datadir=Path(os.environ.get("RACER_TORCS_DATA", DEBIAN_DATADIR)),
        overlay=Path(os.environ.get("RACER_TORCS_OVERLAY", REPO_ROOT / "build" / "torcs")) / "lib",
    )
