"""Processes racer starts (TORCS, Xvfb): each in its own process group, checked and stopped by its own PID,
never by name."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
from collections.abc import Callable, Iterable
from pathlib import Path


class OwnProcess:
    """The one process an object started (``self._proc``, a Popen or None): whether it runs, and its PID."""

    _proc: subprocess.Popen | None = None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None


def process_exists(pid: int) -> bool:
    """True while a process ``pid`` exists (this user's or another's)."""
    try:
        os.kill(pid, 0)  # signal 0: no signal, only the check
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        pass
    return True


def die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Have the kernel send SIGTERM to this child (TORCS, Xvfb) when the process that started it dies."""
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def stop_group(proc: subprocess.Popen, grace: float = 2.0) -> None:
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


def sweep_orphans(paths: Iterable[Path], owner: Callable[[Path], int], remove: Callable[[Path], None]) -> list[Path]:
    """``remove`` each of ``paths`` whose owner process is gone (a run killed by SIGKILL cannot clean up after
    itself); ``owner(path)`` is its owner's PID, or raises OSError or ValueError where none can be read (the path
    stays). Returns the removed paths."""
    removed = []
    for path in paths:
        try:
            pid = owner(path)
        except (OSError, ValueError):
            continue
        if not process_exists(pid):
            remove(path)
            removed.append(path)
    return removed
