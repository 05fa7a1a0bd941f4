"""Per-episode totals of a TorcsEnv, as a stateless TorchRL transform.

Adds ``("episode", KEY)`` entries, each shaped ``batch + (1,)``, to every
reset and step output:

    laps            int64    laps completed so far in the episode
    best_lap_time   float32  fastest of them, s (0 until the first lap)
    stale_ticks     int64    ticks the server simulated on a stale command
    ticks           int64    steps taken
    return          float32  sum of rewards

With ``race=True`` (the stack sets it for stage 2's observation) also:

    start_position    int64  the grid slot, the race position at the reset
    positions_gained  int64  start_position minus the race position now
    contacts          int64  contacts with other cars so far (the env's ``"contact"``)

The totals travel in the tensordict (read from the previous step's root), so
they work unchanged under ParallelEnv and the collectors.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from racer.keys import CONTACT, EPISODE, LAP_TIME, SCR, STALE_TICKS

_FIELDS = {
    "laps": torch.int64,
    "best_lap_time": torch.float32,
    STALE_TICKS: torch.int64,
    "ticks": torch.int64,
    "return": torch.float32,
}
_RACE_FIELDS = {"start_position": torch.int64, "positions_gained": torch.int64, "contacts": torch.int64}


class EpisodeStats(Transform):
    """Accumulates laps, best lap time, stale ticks, ticks and return per episode (and with ``race``, the
    start position, positions gained and contacts).

    Reads ``"lap_time"``, ``"stale_ticks"`` and ``"reward"`` of each step (with ``race`` also
    ``("scr", "racePos")`` and ``"contact"``), as written by :class:`racer.envs.TorcsEnv`.
    """

    def __init__(self, race: bool = False) -> None:
        self.fields = {**_FIELDS, **(_RACE_FIELDS if race else {})}
        super().__init__(in_keys=[], out_keys=[(EPISODE, k) for k in self.fields])
        self.race = race

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = tensordict_reset.batch_size + (1,)
        for name, dtype in self.fields.items():
            tensordict_reset.set((EPISODE, name), torch.zeros(shape, dtype=dtype))
        if self.race:
            tensordict_reset.set((EPISODE, "start_position"), tensordict_reset.get((SCR, "racePos")).long())
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        lap = next_tensordict.get(LAP_TIME)
        laps = tensordict.get((EPISODE, "laps")) + (lap > 0).long()
        best = tensordict.get((EPISODE, "best_lap_time"))
        best = torch.where((lap > 0) & ((best == 0) | (lap < best)), lap, best)
        next_tensordict.set((EPISODE, "laps"), laps)
        next_tensordict.set((EPISODE, "best_lap_time"), best)
        next_tensordict.set((EPISODE, STALE_TICKS), tensordict.get((EPISODE, STALE_TICKS)) + next_tensordict.get(STALE_TICKS))
        next_tensordict.set((EPISODE, "ticks"), tensordict.get((EPISODE, "ticks")) + 1)
        next_tensordict.set((EPISODE, "return"), tensordict.get((EPISODE, "return")) + next_tensordict.get("reward"))
        if self.race:
            start = tensordict.get((EPISODE, "start_position"))
            next_tensordict.set((EPISODE, "start_position"), start)
            next_tensordict.set((EPISODE, "positions_gained"), start - next_tensordict.get((SCR, "racePos")).long())
            next_tensordict.set((EPISODE, "contacts"), tensordict.get((EPISODE, "contacts")) + next_tensordict.get(CONTACT))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape + (1,)
        observation_spec[EPISODE] = Composite(
            {name: Unbounded(shape=shape, dtype=dtype) for name, dtype in self.fields.items()}, shape=observation_spec.shape
        )
        return observation_spec
