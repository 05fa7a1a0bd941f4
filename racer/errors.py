"""From library exceptions to exit messages, for the ``python -m`` entry points only.

Library code raises ordinary exceptions (``ValueError``, ``FileNotFoundError``,
``KeyError``, racer's own ``TorcsCrashed`` / ``PortBusy``); an entry point
wrapped in :func:`exit_on_error` prints the message, without a traceback, and
exits with status 2. ``RACER_TRACEBACK=1`` keeps the traceback.
"""

from __future__ import annotations

import functools
import os
import sys

from racer.envs.torcs.instance import PortBusy, TorcsCrashed

#: What a user can fix from the message alone.
USER_ERRORS = (ValueError, FileNotFoundError, KeyError, PortBusy, TorcsCrashed)


def exit_on_error(main):
    """Wrap an entry point's main: a :data:`USER_ERRORS` exception becomes ``error: MESSAGE`` and exit 2."""

    @functools.wraps(main)
    def wrapped(*args, **kwargs):
        try:
            return main(*args, **kwargs)
        except USER_ERRORS as e:
            if os.environ.get("RACER_TRACEBACK") == "1":
                raise
            message = e.args[0] if isinstance(e, KeyError) and e.args else e
            print(f"error: {message}", file=sys.stderr)
            raise SystemExit(2) from None

    return wrapped
