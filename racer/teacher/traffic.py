"""Opponent awareness for the planning teacher: brake for a slower car ahead, pass it on the side with room,
and hold the line against cars behind (they are not looked at).

Each tick, the 36 ``opponents`` sectors (m, 10 degrees each from behind,
counter-clockwise: sector 18 looks straight ahead, 19 and up to the right) give
every car in range a position relative to the car: ``x`` m ahead and ``y`` m to
the right, from the sector's middle bearing (a sector is 10 degrees wide: 1.7 m
across at 10 m, 7 m at 40 m; the test of a car that blocks matters close
behind it, where the estimate is good). A car is in the corridor when
``0 < x < look`` and ``|y| < corridor``; the nearest such car that blocks
(Following, below) is the one to deal with. Its closing speed comes from its ``x`` a tick before (the same car
while ``x`` moves less than ``jump`` m a tick).

- **Passing** (where the plan ahead is straight enough, ``passing``): the
  car's offset from the track axis is ours minus its ``y``; the side we are
  on already (or, squarely behind it, the side with more room between it and
  an edge; with ``pass_inside``, the inside of the plan's next bend) is
  taken, and the line to follow becomes its offset plus or minus
  ``clearance`` m (at least ``edge`` m from the edge), held until that car is
  ``gap`` m behind (followed from tick to tick by its distance ahead, on any
  side within ``pass_window`` m: the sectors' bearings are too coarse at 20 m
  to tell 3 m aside from in the path). When that side has no room, or its
  line runs within ``pass_others`` m of another car along the way, the other
  side is taken, and when neither is free, the planner follows. A pass is
  given up where the plan bends while the other car is still ahead. A side
  the caller sets (``side``: a pass command) is the only one taken: without
  room there the planner follows, a pass under way on the other side is
  given up while the other car is still ahead, and a bend gives a pass up
  once it has shown for :data:`COMMANDED_BEND_TICKS` ticks in a row. With ``hold`` no pass starts
  and every car ahead in the corridor is followed.
- **Alongside** (a car within ``gap`` m fore or aft): the line (a pass's, or
  the plan's) is moved away from it until it is ``alongside`` m from its
  centre on our side, as far as the track allows; a line that far already is
  left alone (with ``alongside_pull``, it is drawn to that line too).
- **Following**: the nearest car ahead that blocks (``|y| < width``, or ``|y| <
  width + near_margin`` within ``gap + near`` m, where a swerve reaches the
  path before the sectors show it there; a nearer car beside the path does not
  hide it) caps the speed at its speed plus
  ``follow_gain`` times the distance beyond the gap (``v_o + k (x - gap -
  headway v_o)``), so the car brakes to the other's speed before it reaches
  it, and slower still inside the gap.

With no car in the corridor :meth:`Traffic.update` returns ``(None, None)`` and
the planner drives its own plan: on an empty track every lap is the same to
the millisecond as without this module.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racer.protocol import OPPONENT_BEARINGS, OPPONENT_RANGE, TICK_SECONDS

_BEARING = np.array(OPPONENT_BEARINGS)
_COS, _SIN = np.cos(_BEARING), np.sin(_BEARING)
_HALF_SECTOR = np.sin(np.radians(5.0))  # m across per m ahead: half a sector's width, the bearing's uncertainty
#: Ticks a pass on a commanded side runs on while the plan ahead bends before it is given up: its line may lie
#: across the track from the plan, and a bend at the edge of the look ahead shows one tick and not the next.
COMMANDED_BEND_TICKS = 10


@dataclass
class TrafficRules:
    """The distances and gains of :class:`Traffic` (m, s); set by hand, not tuned. The config node ``traffic``
    of racer.train and racer.evaluate; ``traffic=cautious`` (``conf/traffic/cautious.yaml``) passes less.

    Attributes:
        look: m ahead within which a car counts. corridor: m either side of the car's path that count.
        width: |y| below which the car ahead blocks the path (two cars' width and a little).
        gap: m, centre to centre, kept behind a car ahead at a standstill, and the fore-and-aft reach of "alongside".
        headway: s of the other car's speed added to ``gap`` behind it.
        follow_gain: 1/s, speed allowed per m beyond the gap.
        clearance: m beside the other car's centre when passing. edge: m kept from the track's edge.
        jump: m a tick beyond which the nearest car is taken for another.
        pass_window: m either side within which the car being passed is followed until it is behind.
        near, near_margin: a car less than ``gap + near`` m ahead is followed already at ``|y| < width +
            near_margin`` (a car that close can swerve into the path before the sectors show it there), unless
            it is the car a pass under way goes by.
        alongside: m kept beside the centre of a car within ``gap`` m fore or aft.
        alongside_pull: draw the line to ``alongside`` m beside such a car even where it runs farther away.
        pass_others: m a pass's line keeps from the other cars along the way (0: they are not looked at).
        pass_inside: behind a car that may be squarely in the path (``|y|`` within ``width / 2`` once the
            sector's half width, ``x sin 5°``, is taken off: at 20 m a car in either sector straight ahead), pass
            on the inside of the plan's next bend (where it has room) rather than on the side of its estimate
            or with more room: one side for the whole straight, whatever line the other car holds on it.
    """

    look: float = 80.0
    corridor: float = 4.0
    width: float = 2.4
    gap: float = 6.0
    headway: float = 0.25
    follow_gain: float = 1.0
    clearance: float = 3.0
    edge: float = 1.5
    jump: float = 3.0
    pass_window: float = 8.0
    near: float = 8.0
    near_margin: float = 1.0
    alongside: float = 3.5
    alongside_pull: bool = False
    pass_others: float = 3.0
    pass_inside: bool = False

    def __post_init__(self) -> None:
        bad = [f"traffic.{k}={v}" for k, v in vars(self).items() if not isinstance(v, bool) and v < 0]
        if bad:
            raise ValueError(f"{', '.join(bad)}: give the traffic rules' distances, times and gains >= 0")


class Traffic:
    """The planner's view of the cars around it; one per car, called every tick of an episode in order."""

    def __init__(self, rules: TrafficRules | None = None) -> None:
        self.rules = rules or TrafficRules()
        self.reset()

    def reset(self) -> None:
        self._x: float | None = None  # m, the nearest car ahead a tick before
        self._closing = 0.0  # m/s
        self._side = 0  # +1 passing on the left, -1 on the right, 0 none chosen
        self._pass: float | None = None  # m, the line of a pass under way (offset from the axis)
        self._pass_x = 0.0  # m, how far ahead the car being passed is
        self._bent = 0  # ticks in a row of a pass under way with the plan ahead bending

    @property
    def pass_side(self) -> int:
        """The side of the pass under way after the last :meth:`update`: +1 left, -1 right, 0 none."""
        return self._side if self._pass is not None else 0

    def update(self, opponents: np.ndarray, v: float, d: float, half_width: float, passing: bool = True,
               plan: float | None = None, bend: int = 0, side: int = 0,
               hold: bool = False) -> tuple[float | None, float | None]:  # fmt: skip
        """``(line, speed cap)`` for this tick: the offset from the axis to follow (m, + left; None: the plan's
        line) and the highest speed allowed (m/s; None: the plan's).

        Args:
            opponents: the 36 sectors, m. v: the car's speed, m/s. d: its offset from the axis, m (+ left).
            half_width: m, half the track's width here. passing: the plan ahead allows leaving the line to pass
                (False in corners: then the car follows, and a pass under way is given up while the other car is
                still ahead). plan: m, the plan's line here (offset from the axis; None: ours, ``d``).
            bend: the side of the plan's next bend (+1 left, -1 right, 0 none), for ``pass_inside``.
            side: the only side to pass on (+1 left, -1 right; 0: the side the rules choose).
            hold: pass no car: a pass under way is given up while its car is still ahead, and the nearest car
                ahead in the corridor is followed whether it blocks the path or not.
        """
        r = self.rules
        passing = passing and not hold
        x, y = opponents * _COS, opponents * _SIN
        around = (opponents < OPPONENT_RANGE) & (x > -r.gap) & (x < r.look)
        seen = around & (np.abs(y) < r.corridor)
        reach = half_width - r.edge
        line = self._passing(x, y, around, passing, reach, side)
        if not seen.any():
            if line is None:
                self.reset()
            return line, None
        beside = seen & (np.abs(x) < r.gap)
        if beside.any():  # keep the clearance from a car alongside, on our side of it
            j = int(np.argmin(np.where(beside, np.abs(y), np.inf)))
            base = line if line is not None else (d if plan is None else plan)
            clear = self._keep_clear(base, d - float(y[j]), 1 if y[j] > 0 else -1, reach)
            line = clear if clear is not None else line
        ahead = seen & (x > 0.0)
        if not ahead.any():
            return line, None
        passed = np.abs(x - self._pass_x) < r.jump if self._pass is not None else np.zeros(len(x), bool)
        near = ~passed & (x < r.gap + r.near) & (np.abs(y) < r.width + r.near_margin)  # a swerve would hit
        blocks = ahead if hold else ahead & ((np.abs(y) < r.width) | near)
        i = int(np.argmin(np.where(blocks if blocks.any() else ahead, x, np.inf)))  # the nearest car in the way
        xb, yb = float(x[i]), float(y[i])
        if self._x is not None and abs(self._x - xb) < r.jump:
            self._closing = 0.7 * self._closing + 0.3 * (self._x - xb) / TICK_SECONDS
        else:
            self._closing = 0.0  # another car (or the first sight of one)
            if self._pass is None:
                self._side = 0
        self._x = xb
        if not blocks[i]:
            return line, None
        # it blocks the path: follow it, and start passing where the plan allows
        other_v = max(v - self._closing, 0.0)
        cap = max(other_v + r.follow_gain * (xb - r.gap - r.headway * other_v), 0.0)
        if passing and line is None and self._pass is None:
            other = d - yb
            if side:  # the side asked for, or none
                self._side = side
            elif not self._side:  # already offset from it: stay on that side; else the side with more room
                room = 1 if reach - other >= other + reach else -1
                if r.pass_inside and bend and abs(yb) - xb * _HALF_SECTOR <= r.width / 2:
                    self._side = bend  # it may be squarely ahead: the next bend's inside
                else:
                    self._side = (1 if yb > 0 else -1) if abs(yb) > r.width / 2 else room
            free = around & (np.arange(len(x)) != i) & (x < xb + r.gap)  # the other cars beside the way past
            others = d - y[free]  # their offsets from the axis
            line = self._beside(other, self._side, reach, others)
            if line is None and not side:  # no room on that side: the other, if it has room
                line = self._beside(other, -self._side, reach, others)
                self._side = -self._side if line is not None else self._side
            self._pass, self._pass_x, self._bent = line, xb, 0
        return line, cap

    def _passing(self, x: np.ndarray, y: np.ndarray, around: np.ndarray, passing: bool, reach: float,
                 side: int = 0) -> float | None:  # fmt: skip
        """The line of a pass under way, while the car being passed (followed by its distance ahead from tick
        to tick, at any side within ``pass_window`` m) is not yet ``gap`` m behind; None when no pass runs or it
        ended (passed, lost sight, no room, or, with the car still ahead, a corner or a ``side`` other than the
        pass's)."""
        r = self.rules
        if self._pass is None:
            return None
        tracked = around & (np.abs(y) < r.pass_window) & (np.abs(x - self._pass_x) < r.jump)
        if not tracked.any() or abs(self._pass) > reach:
            self._pass = None
            return None
        i = int(np.argmin(np.where(tracked, np.abs(x - self._pass_x), np.inf)))
        self._pass_x = float(x[i])
        self._bent = 0 if passing else self._bent + 1
        bent = self._bent > (COMMANDED_BEND_TICKS if side else 0)
        if (bent or side and side != self._side) and self._pass_x > 0.0:
            self._pass = None
            return None
        return self._pass

    def _beside(self, other: float, side: int, reach: float, others: np.ndarray = np.empty(0)) -> float | None:
        """The offset ``clearance`` m to ``side`` (+1 left) of a car at offset ``other``; None off the track or
        within ``pass_others`` m of any of ``others`` (the offsets of the other cars along the way)."""
        line = other + side * self.rules.clearance
        if abs(line) > reach or (np.abs(others - line) < self.rules.pass_others).any():
            return None
        return line

    def _keep_clear(self, base: float, other: float, side: int, reach: float) -> float | None:
        """The line that keeps ``alongside`` m to ``side`` (+1 left) of a car alongside at offset ``other`` (or
        the edge of the ``reach`` m either side of the axis, where that is nearer); None where ``base``, the
        line followed, is that far to that side already, unless ``alongside_pull``."""
        clear = min(max(other + side * self.rules.alongside, -reach), reach)
        return None if side * (base - clear) >= 0 and not self.rules.alongside_pull else clear


__all__ = ["Traffic", "TrafficRules"]


def pass_side(expert) -> int:
    """The side of the pass ``expert`` (a policy with a :class:`Traffic` view as ``traffic``, the planner's) has
    under way after its last action: +1 left, -1 right, 0 none, and 0 for an expert without a traffic view."""
    traffic = getattr(expert, "traffic", None)
    return traffic.pass_side if isinstance(traffic, Traffic) else 0
