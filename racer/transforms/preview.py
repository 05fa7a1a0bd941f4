"""Track preview: the track model's curvature ahead of the car, appended to the observation.

With ``transforms.preview=[20,50,100]`` the observation grows by one value per
distance: the curvature of the track's axis (1/m, positive to the left) at
``distFromStart + d`` for each ``d`` (m), times :data:`PREVIEW_SCALE` (so a
40 m radius reads 1), from a :class:`racer.track.TrackModel` built on a
warm-up lap (``racer.warmup.track_model``). An empty preview (the default)
leaves Table 1's 32 (68) values alone.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from typing import TYPE_CHECKING

from racer.keys import OBSERVATION, SCR

if TYPE_CHECKING:
    from racer.track.model import TrackModel

__all__ = ["PREVIEW_SCALE", "TrackPreview", "check_preview"]

PREVIEW_SCALE = 40.0  # m: curvature (1/m) times this, so a 40 m radius reads 1


def check_preview(preview) -> tuple[float, ...]:
    """``preview`` as a tuple of distances (m), each positive and finite; a bad one raises naming it."""
    out = tuple(float(d) for d in preview)
    for d in out:
        if not 0 < d < 1e4:
            raise ValueError(f"transforms.preview has {d}: give distances ahead of the car in metres, each in (0, 10000)")
    return out


class TrackPreview(Transform):
    """Appends the model's scaled curvature at ``distFromStart + d`` for each of ``ahead`` to ``"observation"``.

    Reads ``("scr", "distFromStart")`` (m, ``batch + (1,)``) and ``"observation"`` (``batch + (n,)``); writes
    ``"observation"`` as ``batch + (n + len(ahead),)``, float32. Place it after
    :class:`racer.transforms.ObservationVector` (and before any normalisation).

    Args:
        model: the track's model (the track the env races).
        ahead: m ahead of the car, one observation value each.
    """

    def __init__(self, model: "TrackModel", ahead) -> None:
        self.ahead = check_preview(ahead)
        if not self.ahead:
            raise ValueError("TrackPreview needs at least one distance ahead")
        super().__init__(in_keys=[SCR, OBSERVATION], out_keys=[OBSERVATION])
        self.model = model
        self.register_buffer("_ahead", torch.tensor(self.ahead, dtype=torch.float64))
        self.register_buffer("_k", torch.from_numpy(model.curvature * PREVIEW_SCALE))

    def preview(self, dist_from_start: torch.Tensor) -> torch.Tensor:
        """``batch + (len(ahead),)`` float32 for ``distFromStart`` (m, ``batch + (1,)``)."""
        m = self.model
        x = ((dist_from_start.to(torch.float64) + self._ahead) % m.length) / m.step
        i = x.floor().long()
        f = x - i
        n = len(self._k)
        return (self._k[i % n] * (1 - f) + self._k[(i + 1) % n] * f).to(torch.float32)

    def _write(self, out: TensorDictBase) -> TensorDictBase:
        extra = self.preview(out.get((SCR, "distFromStart")))
        return out.set(OBSERVATION, torch.cat([out.get(OBSERVATION), extra], dim=-1))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec[OBSERVATION]
        size = spec.shape[-1] + len(self.ahead)
        observation_spec[OBSERVATION] = Unbounded(shape=spec.shape[:-1] + (size,), dtype=torch.float32)
        return observation_spec
