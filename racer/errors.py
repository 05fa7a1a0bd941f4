"""From library exceptions to exit messages, for the ``python -m`` entry points only.

Library code raises ordinary exceptions (``ValueError``, ``FileNotFoundError``,
``KeyError``, racer's own ``TorcsCrashed`` / ``PortBusy`` / ``TorcsNotInstalled`` / ``WarmupFailed`` /
``DiskFull``, and a rendering instance's ``DisplayFailed`` / ``FrameMismatch``); an entry point
wrapped in :func:`exit_on_error` prints the message, without a traceback, and
exits with status 2; :func:`run` gives Hydra's own configuration errors the same status. ``RACER_TRACEBACK=1`` keeps the traceback. SIGTERM (a
scheduler's stop, ``timeout``, ``kill``) becomes ``SystemExit(143)`` in the
main thread, so the run's ``finally`` clauses stop its TORCS processes and
remove their work folders as on Ctrl-C; what was written atomically stays. A
library that turns that ``SystemExit`` into an error of its own (tensordict's
``to_module`` context does, inside a loss) still ends the run with status 143.
"""

from __future__ import annotations

import functools
import os
import signal
import sys
import threading

from racer.atomic import DiskFull
from racer.envs.torcs.camera import DisplayFailed, FrameMismatch
from racer.envs.torcs.instance import PortBusy, TorcsCrashed
from racer.envs.torcs.paths import TorcsNotInstalled
from racer.warmup.lap import WarmupFailed

#: What a user can fix from the message alone.
USER_ERRORS = (ValueError, FileNotFoundError, KeyError, PortBusy, TorcsCrashed, TorcsNotInstalled, DisplayFailed,
               FrameMismatch, WarmupFailed, DiskFull)  # fmt: skip


_started = False  # an entry point's own main has begun (Hydra composed its configuration)
_stopped_by = None  # the signal number once SIGTERM has arrived


def exit_on_error(main):
    """Wrap an entry point's main: a :data:`USER_ERRORS` exception becomes ``error: MESSAGE`` and exit 2."""

    @functools.wraps(main)
    def wrapped(*args, **kwargs):
        global _started, _stopped_by
        _started, _stopped_by = True, None
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, _stop)
        try:
            return main(*args, **kwargs)
        except Exception as e:
            if _stopped_by is not None:  # the stop, turned into another error on its way out
                raise SystemExit(128 + _stopped_by) from e
            if not isinstance(e, USER_ERRORS):
                raise
            if os.environ.get("RACER_TRACEBACK") == "1":
                raise
            message = e.args[0] if isinstance(e, KeyError) and e.args else e
            print(f"error: {message}", file=sys.stderr)
            raise SystemExit(2) from None

    return wrapped


def run(main) -> None:
    """Call a ``@hydra.main`` entry point (its function wrapped in :func:`exit_on_error`) from ``__main__``.

    Hydra reports its own errors, met before the entry point begins (``+exp=nosuch``, an override that does not
    parse, a value of the wrong type), and exits 1; they are the user's to fix, so they exit 2 like every other
    user error. An exit 1 after the entry point began (a bug's traceback) stays 1."""
    try:
        main()
    except SystemExit as e:
        if e.code == 1 and not _started:
            raise SystemExit(2) from None
        raise


def _stop(signum, frame):
    global _stopped_by
    _stopped_by = signum
    print("stopped by SIGTERM: closing TORCS; resume=RUN goes on from the last checkpoint or stage", file=sys.stderr)
    raise SystemExit(128 + signum)
