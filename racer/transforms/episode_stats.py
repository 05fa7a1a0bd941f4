"""Per-episode totals of a TorcsEnv, as a stateless TorchRL transform.

Adds ``("episode", KEY)`` entries, each shaped ``batch + (1,)``, to every
reset and step output:

    laps            int64    laps completed so far in the episode
    best_lap_time   float32  fastest of them, s (0 until the first lap)
    stale_ticks     int64    ticks the server simulated on a stale command
    ticks           int64    steps taken
    return          float32  sum of rewards

The totals travel in the tensordict (read from the previous step's root), so
they work unchanged under ParallelEnv and the collectors.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from racer.keys import EPISODE, LAP_TIME, STALE_TICKS

_FIELDS = {
    "laps": torch.int64,
    "best_lap_time": torch.float32,
    STALE_TICKS: torch.int64,
    "ticks": torch.int64,
    "return": torch.float32,
}


class EpisodeStats(Transform):
    """Accumulates laps, best lap time, stale ticks, ticks and return per episode.

    Reads ``"lap_time"``, ``"stale_ticks"`` and ``"reward"`` of each step
    (as written by :class:`racer.envs.TorcsEnv`).
    """

    def __init__(self) -> None:
        super().__init__(in_keys=[], out_keys=[(EPISODE, k) for k in _FIELDS])

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = tensordict_reset.batch_size + (1,)
        for name, dtype in _FIELDS.items():
            tensordict_reset.set((EPISODE, name), torch.zeros(shape, dtype=dtype))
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
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape + (1,)
        observation_spec[EPISODE] = Composite(
            {name: Unbounded(shape=shape, dtype=dtype) for name, dtype in _FIELDS.items()}, shape=observation_spec.shape
        )
        return observation_spec
