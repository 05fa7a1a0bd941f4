"""UDP client for one SCR server: identify, exchange once per tick, drain, restart.

The client owns one connected UDP socket. Each :meth:`ScrClient.exchange`
sends one command and returns the newest sensor message. Messages that queued
up while the caller was busy (the server simulated on without a fresh reply)
are drained and counted in :attr:`ScrClient.stale_ticks`, so the caller never
falls behind the simulation for good.
"""

from __future__ import annotations

import errno
import select
import socket
import time
from collections.abc import Callable

import numpy as np

from racer import protocol
from racer.protocol import Command

_MAX_DATAGRAM = 65536


class ServerLost(ConnectionError):
    """The SCR server stopped answering (TORCS exited, crashed or hangs)."""


class RaceOver(Exception):
    """The server sent ``***shutdown***``: the race has ended."""


class ScrClient:
    """Talks to one ``scr_server`` driver over UDP.

    Args:
        port: UDP port of the server (3001 + driver index by default).
        host: server address; loopback by default.
        angles: the 19 range-finder angles in degrees, sent at identification.
        server_timeout: seconds without any datagram after which the server
            counts as lost (:class:`ServerLost`).
        identify_interval: seconds between identification attempts.
    """

    def __init__(
        self,
        port: int = 3001,
        host: str = "127.0.0.1",
        angles: tuple[float, ...] = protocol.DEFAULT_ANGLES,
        server_timeout: float = 2.0,
        identify_interval: float = 0.02,
    ) -> None:
        self.address = (host, int(port))
        self._identify_msg = protocol.format_identify(angles)
        self.server_timeout = float(server_timeout)
        self.identify_interval = float(identify_interval)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._sock.connect(self.address)
        self._sock.setblocking(False)
        self._buf = np.empty(protocol.SENSOR_SIZE, dtype=np.float64)
        #: Ticks the server simulated on a stale command since :meth:`identify`.
        self.stale_ticks = 0

    @property
    def local_address(self) -> tuple[str, int]:
        """(address, port) of this client's socket: what the server sees as the sender."""
        return self._sock.getsockname()

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> ScrClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- datagram primitives -------------------------------------------------

    def _send(self, data: bytes) -> None:
        try:
            self._sock.send(data)
        except ConnectionRefusedError:
            pass  # an ICMP error from an earlier datagram; the next receive reports it

    def _recv(self, timeout: float) -> bytes | None:
        """One datagram, or None when none arrives within ``timeout`` seconds."""
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
        if not ready:
            return None
        try:
            return self._sock.recv(_MAX_DATAGRAM)
        except ConnectionRefusedError:
            return b""  # nobody listens on the port (yet)
        except OSError as e:  # pragma: no cover - unusual socket errors
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return None
            raise

    def _drain(self, first: bytes | None) -> bytes | None:
        """Return the newest queued datagram (``first`` if none is queued).

        Every sensor message passed over counts as a stale tick: the server
        sent it and simulated on without a reply to it.
        """
        newest = first
        while True:
            try:
                data = self._sock.recv(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                return newest
            if newest is not None and newest.startswith(b"("):
                self.stale_ticks += 1
            newest = data

    # -- protocol ------------------------------------------------------------

    def identify(self, deadline: float = 10.0, alive: Callable[[], None] | None = None,
                 first: float | None = None) -> np.ndarray:  # fmt: skip
        """Identify, retrying every ``identify_interval`` s, and return the first sensor vector.

        ``alive``, called before each try, may raise to end the wait at once (a server process that died).
        Raises :class:`ServerLost` when no server answers within ``deadline`` seconds, or when the first
        sensor message does not follow within ``first`` s (default ``server_timeout``; a rendering TORCS loads
        its car models between the two).
        """
        end = time.monotonic() + deadline
        self.stale_ticks = 0
        while True:
            if alive is not None:
                alive()
            sent = time.monotonic()
            self._send(self._identify_msg)
            reply = self._recv(self.identify_interval)
            if reply is not None and reply.startswith(protocol.IDENTIFIED):
                break
            if reply == b"":  # port closed (TORCS between races): wait out the interval
                time.sleep(max(0.0, self.identify_interval - (time.monotonic() - sent)))
            if time.monotonic() > end:
                raise ServerLost(
                    f"no SCR server answered on {self.address[0]}:{self.address[1]} within {deadline:.1f} s; "
                    "is TORCS running with scr_server on this port?"
                )
        return self._next_sensors(time.monotonic() + (self.server_timeout if first is None else first))

    def exchange(self, cmd: Command) -> np.ndarray:
        """Send ``cmd`` and return the newest sensor vector: :meth:`send_command` then :meth:`receive`."""
        self.send_command(cmd)
        return self.receive()

    def send_command(self, cmd: Command) -> None:
        """Send this tick's command.

        A sensor message already queued before ``cmd`` goes out means the
        server gave up waiting (reply timeout) and simulated on with the old
        command: such messages are dropped, counted in :attr:`stale_ticks`, and
        ``cmd`` answers the newest one, so the client is back in step with the
        server after a single exchange, however long the caller stalled.
        Raises :class:`RaceOver` when ``***shutdown***`` was queued.
        """
        pending = self._drain(None)
        if pending is not None:
            if pending.startswith(protocol.SHUTDOWN):
                raise RaceOver("the race is over (***shutdown***)")
            if pending.startswith(b"("):
                self.stale_ticks += 1
        self._send(protocol.format_command(cmd))

    def receive(self) -> np.ndarray:
        """The next sensor vector (shape ``(protocol.SENSOR_SIZE,)``), drained to the newest.

        The returned array is reused by the next call; copy it to keep it.
        Raises :class:`RaceOver` on ``***shutdown***`` and :class:`ServerLost`
        when no message arrives within ``server_timeout`` seconds.
        """
        return self._next_sensors(time.monotonic() + self.server_timeout)

    def restart(self, deadline: float = 10.0, alive: Callable[[], None] | None = None,
                first: float | None = None) -> np.ndarray:  # fmt: skip
        """Ask for a restart (meta 1), wait for the new race and identify again (``alive``, ``first`` as
        :meth:`identify`'s).

        Returns the first sensor vector of the new race.
        """
        self._send(protocol.format_command(Command(meta=1)))
        end = time.monotonic() + self.server_timeout
        while True:
            data = self._recv(end - time.monotonic())
            if data is None:
                raise ServerLost(
                    f"the SCR server on port {self.address[1]} did not confirm the restart "
                    f"within {self.server_timeout:.1f} s"
                )
            if data.startswith(protocol.RESTART) or data.startswith(protocol.SHUTDOWN) or data == b"":
                break
            if data.startswith(b"("):
                # A message sent before the server read our restart: answer it again.
                self._send(protocol.format_command(Command(meta=1)))
        return self.identify(deadline, alive, first)

    def _next_sensors(self, end: float) -> np.ndarray:
        while True:
            data = self._recv(end - time.monotonic())
            if data is None:
                raise ServerLost(
                    f"the SCR server on port {self.address[1]} sent nothing for {self.server_timeout:.1f} s "
                    "(TORCS exited, crashed or hangs)"
                )
            if data == b"":
                raise ServerLost(f"nothing listens on UDP port {self.address[1]} any more (TORCS exited)")
            data = self._drain(data)
            if data.startswith(protocol.SHUTDOWN):
                raise RaceOver("the race is over (***shutdown***)")
            if data.startswith(b"("):
                return protocol.parse_sensors(data.rstrip(b"\0"), out=self._buf)
            # anything else (an old ***identified***, stray bytes): keep waiting
