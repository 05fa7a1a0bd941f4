"""Seed 003's steering task: the policy steers, a constant-speed controller drives the pedals, the start is noisy.

- :class:`ConstantSpeed` (on the way in, before the driving aids): the policy's
  ``"action"`` is the steer alone (``batch + (1,)``, in [-1, 1]); it becomes
  the aids' (steer, accel-brake) with ``accel-brake = clip(gain * (target -
  speedX) / 10, -1, 1)``: full throttle 10 km/h under ``target`` at gain 1,
  braking above it.
- :class:`StartNoise` (on the way in, after the aids): for the first
  ``ticks`` ticks of every episode, N(0, ``sigma``) is added to the SCR
  command's steer (clamped to [-1, 1]), so episodes start from the grid with
  small, different perturbations whatever the policy does. Draws come from
  torch's global generator: a seeded run perturbs the same way.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

from racer.keys import ACTION, COMMAND, EPISODE, SCR

__all__ = ["ConstantSpeed", "StartNoise"]


class ConstantSpeed(Transform):
    """The 1-dim steering action to the aids' 2-dim action, with the pedals holding ``target_kmh``.

    Reads ``"action"`` (``batch + (1,)``) and ``("scr", "speedX")`` (km/h); writes ``"action"``
    (``batch + (2,)``) for :class:`racer.transforms.DrivingAids`. The env's action spec becomes
    Bounded(-1, 1, ``batch + (1,)``). Place it after DrivingAids in the Compose (inverses run last to first).
    """

    def __init__(self, target_kmh: float, gain: float = 1.0) -> None:
        if not target_kmh > 0:
            raise ValueError(f"constant_speed={target_kmh}: give the target speed in km/h, > 0")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[ACTION], out_keys_inv=[ACTION])
        self.target, self.gain = float(target_kmh), float(gain)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        steer = tensordict.get(ACTION, None)
        want = tuple(tensordict.batch_size) + (1,)
        if steer is None or tuple(steer.shape) != want:
            got = None if steer is None else tuple(steer.shape)
            raise ValueError(f"the steering task's {ACTION!r} is the steer alone, shape {want}; got {got}")
        speed = tensordict.get((SCR, "speedX")).to(steer.dtype)
        pedals = (self.gain * (self.target - speed) / 10.0).clamp(-1.0, 1.0)
        return tensordict.set(ACTION, torch.cat([steer, pedals], dim=-1))

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        batch = input_spec.shape
        input_spec["full_action_spec"] = Composite(
            {ACTION: Bounded(-1.0, 1.0, shape=batch + (1,), dtype=torch.float32)}, shape=batch
        )
        return input_spec


class StartNoise(Transform):
    """N(0, ``sigma``) on the SCR command's steer for the first ``ticks`` ticks of each episode.

    Reads ``("episode", "ticks")`` (:class:`racer.transforms.EpisodeStats`, ``batch + (1,)``) and
    ``("command", "steer")`` (``batch + (1,)``); place it before DrivingAids in the Compose, so its inverse
    runs after the aids wrote the command.
    """

    def __init__(self, sigma: float, ticks: int = 150) -> None:
        if sigma < 0 or ticks < 0:
            raise ValueError(f"start_noise={sigma}, start_noise_ticks={ticks}: give sigma >= 0 and ticks >= 0")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[], out_keys_inv=[])
        self.sigma, self.ticks = float(sigma), int(ticks)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.sigma == 0 or self.ticks == 0:
            return tensordict
        ticks = tensordict.get((EPISODE, "ticks"), None)
        if ticks is None:
            raise KeyError(f"StartNoise reads {(EPISODE, 'ticks')!r}: build the env with EpisodeStats in its stack")
        steer = tensordict.get((COMMAND, "steer"))
        early = (ticks < self.ticks).to(steer.dtype)
        noisy = steer + early * torch.randn(steer.shape, dtype=steer.dtype) * self.sigma
        return tensordict.set((COMMAND, "steer"), noisy.clamp(-1.0, 1.0))
