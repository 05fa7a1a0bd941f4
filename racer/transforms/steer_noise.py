"""Previous-steer noise (seed 004, section 4.4.3): the anti-copycat perturbation of index 31.

In training mode, zero-mean Gaussian noise (sigma 0.15 by default) is added
to the previous steering command of ``"observation"`` and the result clipped
to [-1, 1]; in eval mode the observation passes unchanged. The same
:func:`perturb_prev_steer` serves environment steps (through
:class:`PrevSteerNoise` in a TransformedEnv) and offline batches (call the
transform on a batch, or the function on a tensor), so a BC dataset and the
environment cannot drift apart.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from racer.transforms.observation import OBSERVATION, PREV_STEER_INDEX


def perturb_prev_steer(
    obs: torch.Tensor, sigma: float = 0.15, index: int = PREV_STEER_INDEX, generator: torch.Generator | None = None
) -> torch.Tensor:
    """A copy of ``obs`` (``batch + (n,)``) with N(0, sigma) added to ``obs[..., index]``, clipped to [-1, 1]."""
    out = obs.clone()
    noise = torch.randn(obs.shape[:-1], generator=generator, dtype=obs.dtype) * sigma
    out[..., index] = (obs[..., index] + noise).clamp(-1.0, 1.0)
    return out


class PrevSteerNoise(Transform):
    """Applies :func:`perturb_prev_steer` to ``"observation"`` in training mode only.

    Place it after :class:`racer.transforms.ObservationVector`. ``.train()`` and
    ``.eval()`` switch it. TorchRL's TransformedEnv puts its transforms in eval
    mode when built: call ``env.transform.train()`` on a training env.
    """

    def __init__(self, sigma: float = 0.15, index: int = PREV_STEER_INDEX, generator: torch.Generator | None = None):
        if sigma < 0:
            raise ValueError(f"sigma={sigma}: the noise's standard deviation cannot be negative")
        super().__init__(in_keys=[OBSERVATION], out_keys=[OBSERVATION])
        self.sigma, self.index, self.generator = sigma, index, generator

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        if self.training and self.sigma > 0:
            return perturb_prev_steer(obs, self.sigma, self.index, self.generator)
        return obs

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)
