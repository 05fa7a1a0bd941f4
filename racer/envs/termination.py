"""Episode-ending predicates of seed 004, section 3.5, without its sentinel defect.

(i)   |trackPos| > 1.10 for more than 30 consecutive ticks      -> OFF_TRACK (terminates)
(ii)  cos(angle) < 0: driving backwards                          -> REVERSED (terminates)
(iii) damage > 5,000 points                                      -> DAMAGE (terminates)
(iv)  stuck: under 2 m of distRaced over the last 250 ticks      -> STUCK (terminates)
(v)   9,000 ticks (180 s) elapsed                                -> TIME_LIMIT (truncates)
(vi)  the SCR server stopped answering                           -> SERVER_LOST (terminates)
and   the race ended (``***shutdown***``) after its laps         -> RACE_OVER (truncates)

Only the lateral position decides (i): a range finder reading -1 never ends an
episode (the seed's defect truncated every episode at the 2,400 m hairpin).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum


class EndReason(IntEnum):
    """Why an episode ended; stored under the ``"end_reason"`` key (0 while running)."""

    NONE = 0
    OFF_TRACK = 1
    REVERSED = 2
    DAMAGE = 3
    STUCK = 4
    TIME_LIMIT = 5
    SERVER_LOST = 6
    RACE_OVER = 7

    @property
    def truncates(self) -> bool:
        """Time limits truncate (the state is not terminal); failures terminate."""
        return self in (EndReason.TIME_LIMIT, EndReason.RACE_OVER)


@dataclass
class TerminationConfig:
    """Thresholds of the predicates; the defaults are seed 004's.

    Attributes:
        off_track_pos: |trackPos| beyond which a tick counts as off track.
        off_track_ticks: consecutive off-track ticks tolerated (0.6 s at 50 Hz).
        max_damage: damage points that end the episode.
        stuck_distance: m of progress required over ``stuck_ticks``.
        stuck_ticks: window of the stuck detector, ticks.
        max_ticks: ticks before the episode is truncated; 0 disables.
    """

    off_track_pos: float = 1.10
    off_track_ticks: int = 30
    max_damage: float = 5000.0
    stuck_distance: float = 2.0
    stuck_ticks: int = 250
    max_ticks: int = 9000

    @classmethod
    def clean_laps(cls, **overrides) -> TerminationConfig:
        """The clean-lap rule of a scored attempt (racer.tune's trial): the first tick with |trackPos| > 1
        ends the episode as OFF_TRACK."""
        return cls(**{"off_track_pos": 1.0, "off_track_ticks": 0, **overrides})


@dataclass
class TerminationTracker:
    """Keeps the few counters the predicates need across the ticks of one episode."""

    config: TerminationConfig = field(default_factory=TerminationConfig)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.ticks = 0
        self.off_track_run = 0
        self._dist = deque(maxlen=self.config.stuck_ticks + 1)

    def update(self, track_pos: float, angle: float, damage: float, dist_raced: float) -> EndReason:
        """Account one tick (values as SCR reports them) and return why the episode ends, if it does."""
        cfg = self.config
        self.ticks += 1
        self.off_track_run = self.off_track_run + 1 if abs(track_pos) > cfg.off_track_pos else 0
        self._dist.append(dist_raced)
        if self.off_track_run > cfg.off_track_ticks:
            return EndReason.OFF_TRACK
        if math.cos(angle) < 0.0:
            return EndReason.REVERSED
        if damage > cfg.max_damage:
            return EndReason.DAMAGE
        if len(self._dist) > cfg.stuck_ticks and self._dist[-1] - self._dist[0] < cfg.stuck_distance:
            return EndReason.STUCK
        if cfg.max_ticks and self.ticks >= cfg.max_ticks:
            return EndReason.TIME_LIMIT
        return EndReason.NONE
