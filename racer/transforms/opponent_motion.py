"""Opponent motion: how fast the car in each opponent sector closes in, appended to a stage-2 observation.

With ``transforms.opponent_motion=true`` (stage 2 only) the observation grows
by 36 values, one per opponent sector (the order of Table 1's sectors), after
Table 1's 68 and before any track preview: the rate at which that sector's
distance shrinks from one env step to the next (m/s, + closing in, one SCR
tick of ``protocol.TICK_SECONDS`` a step), divided by :data:`MOTION_SCALE` and clipped to
[-1, 1]. A car that moved into a neighbouring sector is matched there (the
previous step's distance in the sector or its two neighbours nearest to this
one); a sector with nobody in range, or whose nearest match differs by
:data:`JUMP` m or more (another car, or the first sight of one), reads 0, as
every sector does right after a reset.

A one-tick observation shows where the other cars are, not how fast they
come nearer; a teacher that brakes for a slower car ahead by its closing speed
(``racer.teacher.traffic``) acts on exactly this, so a student distilled from
it needs it to tell a car it is catching from one it is keeping pace with.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from racer.protocol import OPPONENT_RANGE, TICK_SECONDS
from racer.keys import OBSERVATION, SCR
from racer.transforms.observation import MOTION_COLUMNS

__all__ = ["JUMP", "MOTION_COLUMNS", "MOTION_SCALE", "OpponentMotion", "sector_closing"]

MOTION_SCALE = 20.0  # m/s of closing speed that reads 1
JUMP = 3.0  # m a step beyond which a sector's car is taken for another (150 m/s)


def sector_closing(previous: torch.Tensor, now: torch.Tensor) -> torch.Tensor:
    """The closing speed (m/s, + nearer) of each sector's car from the sectors' distances a step apart.

    ``previous`` and ``now`` are ``batch + (36,)`` (m, 200: nobody in range); each sector of ``now`` is matched
    with the nearest of ``previous``'s same sector and its two neighbours (the sectors wrap around behind the
    car). Returns ``batch + (36,)`` float32, 0 where ``now`` has nobody or the match is :data:`JUMP` m or more away.
    """
    candidates = torch.stack([previous.roll(1, -1), previous, previous.roll(-1, -1)], dim=-1)
    change = candidates - now.unsqueeze(-1)
    best = change.abs().argmin(dim=-1, keepdim=True)
    change = change.gather(-1, best).squeeze(-1)
    seen = (now < OPPONENT_RANGE) & (change.abs() < JUMP)
    return torch.where(seen, change / TICK_SECONDS, torch.zeros_like(change)).to(torch.float32)


class OpponentMotion(Transform):
    """Appends each opponent sector's scaled closing speed (module docstring) to ``"observation"``.

    Reads ``("scr", "opponents")`` (m, ``batch + (36,)``) and ``"observation"`` (``batch + (n,)``); writes
    ``"observation"`` as ``batch + (n + 36,)``, float32, in [-1, 1]. Keeps the last step's sectors (one row per
    env of the batch); a reset starts every env over (all zeros). Place it right after
    :class:`racer.transforms.ObservationVector` at stage 2.
    """

    def __init__(self) -> None:
        super().__init__(in_keys=[SCR, OBSERVATION], out_keys=[OBSERVATION])
        self._previous: torch.Tensor | None = None

    def _write(self, out: TensorDictBase, previous: torch.Tensor | None) -> TensorDictBase:
        """Append the motion since ``previous`` (None: none, a reset) and keep this step's sectors."""
        now = out.get((SCR, "opponents")).to(torch.float64)
        motion = (sector_closing(now if previous is None else previous, now) / MOTION_SCALE).clamp(-1.0, 1.0)
        self._previous = now
        return out.set(OBSERVATION, torch.cat([out.get(OBSERVATION), motion], dim=-1))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict_reset, None)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._previous is None:
            raise RuntimeError("OpponentMotion stepped before a reset: reset the env first")
        return self._write(next_tensordict, self._previous)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec[OBSERVATION]
        size = spec.shape[-1] + MOTION_COLUMNS
        observation_spec[OBSERVATION] = Unbounded(shape=spec.shape[:-1] + (size,), dtype=torch.float32)
        return observation_spec
