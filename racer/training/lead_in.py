"""Lead-in starts: the expert drives each episode's first stretch, so a learner takes over along the lap and in
the pack rather than only at the grid.

A learner that only ever starts from the grid sees the pack at its densest
for a few seconds, then mostly its own mistakes; DAgger's labels are largest
where the learner meets a car it must pass. :class:`LeadIn` hands the car to
the learner once it has raced a distance drawn afresh for every episode
(uniform in ``[low, high]`` m of ``("scr", "distRaced")``), so the learner's
own states start wherever the expert brought the car: beside or behind a
slower car, mid-lap. ``loss.lead_in=M`` gives DAgger's and DA-RB's learner
rollouts such starts (the distance drawn in ``[0, M]``).
"""

from __future__ import annotations

import random

from tensordict import TensorDictBase

from racer.keys import SCR


class LeadIn:
    """The expert's share of each episode: until the car has raced a drawn distance.

    Args:
        low, high: m of ``distRaced`` within which each episode's hand-over distance is drawn (uniform);
            ``low == high`` hands over at that distance every time.
        seed: the draws' own generator's seed (``random.Random``: an int or a string), apart from the run's
            other random parts.
        expert, policy: for :meth:`__call__`, the expert that drives the lead-in and the policy after it
            (``td -> td`` with ``"action"`` set, one car).

    :meth:`leading` tells whether a state is still the expert's; :meth:`start` draws the next episode's
    distance (call it at every reset). ``distance`` is the current episode's.
    """

    def __init__(self, low: float, high: float, seed: int | str = 0, expert=None, policy=None) -> None:
        if not 0.0 <= low <= high:
            raise ValueError(f"lead-in from {low} to {high} m: give 0 <= low <= high (metres raced before the hand-over)")
        self.low, self.high = float(low), float(high)
        self.rng = random.Random(seed)
        self.expert, self.policy = expert, policy
        self.distance = 0.0
        self._raced = None
        self.start()

    def start(self) -> float:
        """Draw the hand-over distance of the episode that begins now (m)."""
        self.distance = self.rng.uniform(self.low, self.high) if self.high > 0 else 0.0
        self._raced = None
        return self.distance

    def leading(self, td: TensorDictBase) -> bool:
        """True while the car of ``td`` (one car) has raced less than this episode's distance (never with a
        distance of 0)."""
        return self.distance > 0 and float(td.get((SCR, "distRaced")).reshape(-1)[0]) < self.distance

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        """The expert's action during the lead-in, the policy's after it; a new episode (``distRaced`` lower
        than a tick before: a reset) draws its distance."""
        raced = float(td.get((SCR, "distRaced")).reshape(-1)[0])
        if self._raced is not None and raced < self._raced:
            self.start()
        self._raced = raced
        return (self.expert if self.leading(td) else self.policy)(td)


__all__ = ["LeadIn"]
