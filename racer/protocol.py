"""The SCR wire protocol: pure conversions between bytes and fields.

Nothing here touches a socket. A sensor message is a run of groups
``(name v1 v2 ...)``; :func:`parse_sensors` accepts them in any order, ignores
names it does not know and raises :class:`ProtocolError` naming the field when a
known one is missing or malformed. :data:`SENSORS` gives each field's count,
unit, range and meaning as the standard server reports them
(``shared/scr/PROTOCOL.md``); the ``rpm`` field is in the server's own unit,
see :data:`SCR_RPM_PER_RPM`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: SCR ``rpm`` field per engine rpm. The standard server reports the engine's
#: angular speed in rad/s times 10, so an idle of 5,000 true rpm reads 5,236:
#: divide the field by this to get rpm.
SCR_RPM_PER_RPM = 2.0 * math.pi / 60.0 * 10.0

#: s of game time between two SCR messages: the server talks to its client every simulation step of 20 ms (50 Hz).
TICK_SECONDS = 0.02

_INF = math.inf


@dataclass(frozen=True)
class SensorField:
    """One sensor field of the standard server: ``count`` values in ``unit``, each within
    [``low``, ``high``] (infinite where the server sets no bound), meaning ``doc``."""

    count: int
    unit: str
    low: float
    high: float
    doc: str

    @property
    def bounded(self) -> bool:
        """True when both bounds are finite."""
        return math.isfinite(self.low) and math.isfinite(self.high)


#: Sensor fields of a standard server, in message order.
SENSORS: dict[str, SensorField] = {
    "angle": SensorField(1, "rad", -math.pi, math.pi, "track tangent minus car yaw, normalised to [-pi, pi]"),
    "curLapTime": SensorField(1, "s", -_INF, _INF, "time in the current lap; negative before the green light"),
    "damage": SensorField(1, "points", 0.0, _INF, "damage taken"),
    "distFromStart": SensorField(1, "m", 0.0, _INF, "distance along the track from the start line, below a lap"),
    "distRaced": SensorField(1, "m", -_INF, _INF, "distance raced since the start (falls when driving backwards)"),
    "fuel": SensorField(1, "l", 0.0, _INF, "fuel in the tank"),
    "gear": SensorField(1, "", -1.0, 7.0, "-1 reverse, 0 neutral, 1..top gear (car1-ow1: 7, the command's top)"),
    "lastLapTime": SensorField(1, "s", 0.0, _INF, "time of the last completed lap, 0 before the first"),
    "opponents": SensorField(36, "m", 0.0, 200.0, "nearest opponent in each 10-degree sector; 200 when none in range"),
    "racePos": SensorField(1, "", 1.0, _INF, "position in the race"),
    "rpm": SensorField(1, "rad/s x 10", 0.0, _INF, "engine speed; true rpm = rpm / SCR_RPM_PER_RPM"),
    "speedX": SensorField(1, "km/h", -_INF, _INF, "speed along the car's longitudinal axis"),
    "speedY": SensorField(1, "km/h", -_INF, _INF, "speed along the car's lateral axis"),
    "speedZ": SensorField(1, "km/h", -_INF, _INF, "speed along the car's vertical axis"),
    "track": SensorField(19, "m", -1.0, 200.0, "distance to the track edge along each range finder; all -1 off the track"),
    "trackPos": SensorField(1, "", -_INF, _INF, "2 x offset from the track axis / width: +1 left edge, -1 right edge"),
    "wheelSpinVel": SensorField(4, "rad/s", -_INF, _INF, "wheel spin, front-left, front-right, rear-left, rear-right"),
    "z": SensorField(1, "m", -_INF, _INF, "height of the car's centre of gravity above the track"),
    "focus": SensorField(5, "m", -1.0, 200.0, "5 beams one degree apart around the requested focus; -1 unless read"),
}

#: m, what the ``opponents`` sectors read with nobody in range (the sensor's reach).
OPPONENT_RANGE: float = SENSORS["opponents"].high
#: rad, the middle of each ``opponents`` sector's bearing (sector i spans [-180 + 10 i, -180 + 10 (i + 1)) degrees
#: from straight ahead, + to the right): a car at distance r in sector i is r cos(b) ahead and r sin(b) to the right.
OPPONENT_BEARINGS: tuple[float, ...] = tuple(math.radians(10.0 * i + 5.0 - 180.0) for i in range(SENSORS["opponents"].count))

#: Value count of each sensor field, in message order.
SENSOR_FIELDS: dict[str, int] = {name: f.count for name, f in SENSORS.items()}

#: Offsets of each field in the flat vector that :func:`parse_sensors` fills.
SENSOR_SLICES: dict[str, slice] = {}
_offset = 0
for _name, _count in SENSOR_FIELDS.items():
    SENSOR_SLICES[_name] = slice(_offset, _offset + _count)
    _offset += _count
#: Length of the flat sensor vector (79 for the standard fields).
SENSOR_SIZE = _offset
del _offset, _name, _count

#: The standard range-finder angles (degrees, negative to the left), as sent in
#: the identification by the reference clients and the golden run.
DEFAULT_ANGLES = (-90, -75, -60, -45, -30, -20, -15, -10, -5, 0, 5, 10, 15, 20, 30, 45, 60, 75, 90)

IDENTIFIED = b"***identified***"
SHUTDOWN = b"***shutdown***"
RESTART = b"***restart***"

_FIELDS_BY_BYTES = {name.encode(): (SENSOR_SLICES[name], n) for name, n in SENSOR_FIELDS.items()}


class ProtocolError(ValueError):
    """A datagram that does not follow the SCR protocol; the message names the field."""


@dataclass(frozen=True)
class Command:
    """One SCR command, as sent by the client each tick.

    accel, brake, clutch in [0, 1]; steer in [-1, 1] (+1 full left); gear from
    -1 (reverse) to the car's top gear, 0 neutral; focus in degrees [-90, 90]
    (360 asks for no reading); meta 1 asks the server to restart the race.
    """

    accel: float = 0.0
    brake: float = 0.0
    gear: int = 1
    steer: float = 0.0
    clutch: float = 0.0
    focus: float = 360.0
    meta: int = 0


def format_identify(angles: tuple[float, ...] = DEFAULT_ANGLES, client_id: str = "SCR") -> bytes:
    """The identification datagram ``SCR(init a1 ... a19)``."""
    if len(angles) != 19:
        raise ValueError(f"range-finder angles: got {len(angles)}, the protocol needs exactly 19")
    for a in angles:
        if not -180 <= a <= 180:
            raise ValueError(f"range-finder angle {a} is outside [-180, 180] degrees")
    return f"{client_id}(init {' '.join(_fmt(a) for a in angles)})".encode()


def format_command(cmd: Command) -> bytes:
    """The command datagram, fields in the standard order."""
    for name in ("accel", "brake", "steer", "clutch", "focus"):
        value = getattr(cmd, name)
        if not math.isfinite(value):
            raise ProtocolError(f"command field {name!r} is {value}; send a finite number")
    return (
        f"(accel {_fmt(cmd.accel)})(brake {_fmt(cmd.brake)})(gear {int(cmd.gear)})"
        f"(steer {_fmt(cmd.steer)})(clutch {_fmt(cmd.clutch)})(focus {_fmt(cmd.focus)})"
        f"(meta {int(cmd.meta)})"
    ).encode()


def parse_sensors(data: bytes, out: np.ndarray | None = None) -> np.ndarray:
    """Parse a sensor message into a flat float64 vector laid out by :data:`SENSOR_SLICES`.

    ``data`` may end with the NUL byte the server appends. Unknown fields are
    ignored and the order of groups is not assumed. ``out``, when given, is
    filled in place (shape ``(SENSOR_SIZE,)``).

    Raises :class:`ProtocolError` naming the field for a missing field, a wrong
    number of values or a value that is not a number.
    """
    if out is None:
        out = np.empty(SENSOR_SIZE, dtype=np.float64)
    seen = 0
    for group in data.rstrip(b"\0").split(b")("):
        name, _, values = group.strip(b"()").partition(b" ")
        known = _FIELDS_BY_BYTES.get(name)
        if known is None:
            continue
        where, count = known
        values = values.split()
        if len(values) != count:
            raise ProtocolError(f"sensor field {name.decode()!r} has {len(values)} values, expected {count}")
        try:
            out[where] = values
        except ValueError:
            shown = b" ".join(values).decode(errors="replace")
            raise ProtocolError(f"sensor field {name.decode()!r} holds a value that is not a number: {shown!r}") from None
        seen += 1
    if seen != len(SENSOR_FIELDS):
        names = {g.strip(b"()").partition(b" ")[0] for g in data.rstrip(b"\0").split(b")(")}
        missing = [n for n in SENSOR_FIELDS if n.encode() not in names]
        if not missing:
            raise ProtocolError("sensor message repeats a field")
        preview = data[:80].decode(errors="replace")
        raise ProtocolError(f"sensor message lacks field {missing[0]!r} (all missing: {missing}); got {preview!r}")
    return out


def sensors_as_dict(flat: np.ndarray) -> dict[str, np.ndarray]:
    """Views of a flat sensor vector, one array per field."""
    return {name: flat[s] for name, s in SENSOR_SLICES.items()}


def _fmt(x: float) -> str:
    return f"{x:g}"
