"""An SCR server that racer did not start: a league's, or a robot started by hand (``env.attach=HOST:PORT``).

:class:`AttachedServer` stands where a :class:`racer.envs.torcs.instance.TorcsInstance` stands in a
:class:`racer.envs.torcs_lane.TorcsLane`, with nothing to start or stop: the lane identifies to the server
and drives the race it runs. A new episode asks the server to restart its race (``(meta 1)``, as the standard
server supports); a server that does not answer after that cannot be restarted from here, and the error says
so. racer keeps no log of such a server, and the server does not report its track's length: it comes from
``env.track_length`` (racer.evaluate fills it from the track model).

    server = AttachedServer.parse("127.0.0.1:3001")   # ValueError naming a malformed address
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field

from racer.envs.torcs.instance import RACE_LOAD_S, TorcsCrashed, check_port
from racer.envs.torcs.race_file import RaceConfig


@dataclass
class AttachedServer:
    """The SCR server at ``host:port``, run by someone else.

    Attributes:
        host: its IPv4 address.
        port: the UDP port of the car racer drives.
        race: what racer assumes the server races (for the records; the server decides).
        client: the address racer's client sends from (set by the lane; the server decides whom it obeys).
        starts: how often a lane began to use it.
    """

    host: str
    port: int
    race: RaceConfig = field(default_factory=RaceConfig)
    client: object = None
    starts: int = 0
    frames: None = None  # racer reads no frames of a server it did not start
    renders: bool = False
    race_load_s: float = RACE_LOAD_S

    @classmethod
    def parse(cls, address: str, race: RaceConfig | None = None) -> "AttachedServer":
        """``HOST:PORT`` (IPv4) as a server; ValueError naming the address and the form otherwise."""
        host, _, port = str(address).rpartition(":")
        try:
            ipaddress.IPv4Address(host)
            number = int(port)
        except ValueError:
            raise ValueError(f"env.attach={address!r}: give the server as IPV4:PORT, e.g. env.attach=127.0.0.1:3001") from None
        check_port(number)
        return cls(host, number, race or RaceConfig())

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        """True once the lane has begun to use it (racer cannot see whether the other side's process runs)."""
        return self.starts > 0

    @property
    def pid(self) -> None:
        return None

    @property
    def log_path(self) -> str:
        return f"(none: racer did not start the server at {self.address})"

    def start(self) -> None:
        """Nothing to start: the lane identifies to the running server."""
        self.starts += 1

    def restart_process(self) -> None:
        """The server stopped answering, or did not come back after ``(meta 1)``: racer cannot restart it."""
        raise TorcsCrashed(
            f"the SCR server at {self.address} (env.attach) did not answer: after a restart request ((meta 1)) "
            "a standard server restarts its race in place, and this one did not come back within the client's "
            "deadline (it ends its race instead, like racer's own robot, or it has stopped). Start its next race by "
            "hand and run again, or leave env.attach unset to let racer start its own TORCS"
        )

    def nudge(self) -> None:
        """Nothing to press: the server's race is the other side's to start."""

    def check_health(self) -> None:
        """Nothing to check from here: the client's deadlines find a server that stopped answering."""

    def track_length(self) -> float:
        """Raises ValueError: the server does not report its track's length (the lane asks only when
        ``env.track_length`` is unset)."""
        raise ValueError(
            f"the SCR server at {self.address} (env.attach) does not report its track's length, which the lap "
            "clock needs (distFromStart over it): give env.track_length=M (m), or race.track=NAME with a track "
            "model of it (racer.evaluate takes the length from the planner's or the preview's model)"
        )

    def log_tail(self, lines: int = 15) -> str:
        return f"(no log: the server at {self.address} is not racer's to read)"

    def ignored_datagrams(self) -> int:
        return 0

    def stop(self, grace: float = 2.0) -> None:
        """Nothing to stop: the server is someone else's."""

    def close(self) -> None:
        """Nothing to close: the lane closes its own socket."""
