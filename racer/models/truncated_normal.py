"""The truncated normal distribution of seed 003's bounded PPO head, exact when the mean lies far past a bound.

    dist = TruncatedNormal(loc, scale, low=-1.0, high=1.0)   # loc, scale: batch + (d,)
    a = dist.sample()                                        # batch + (d,), inside [low, high]
    dist.log_prob(a), dist.entropy()                         # batch (summed over the d values)

``N(loc, scale^2)`` conditioned on ``[low, high]`` (seed 003's eq. 3): density
``phi((x - loc) / scale) / (scale * Z)`` with ``Z = Phi(b) - Phi(a)``, ``a, b = (low - loc) / scale,
(high - loc) / scale``. ``log Z`` is computed from ``log Phi`` (:func:`torch.special.log_ndtr`) on the side of the
interval where the normal's tail is small, so it stays exact when ``loc`` lies many scales beyond a bound (a
policy sure of full lock). TorchRL's ``TruncatedNormal`` clamps ``Phi`` to ``[1e-6, 1 - 1e-6]``: past about 4.75
scales its ``Z`` is held at 1e-6 and its log-prob is wrong by hundreds of nats (loc 1.3, scale 0.0135: -230.8
where the density's is 7.25). PPO's ratio of two such log-probs overflowed in a camera run.
"""

from __future__ import annotations

import math

import torch
from torch import distributions as D
from torch.special import log_ndtr, ndtri

__all__ = ["TruncatedNormal"]

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
_NEWTON = 8  # Newton steps of the sampler's inverse where Phi underflows (a bound over 37.5 scales past loc)


def _log_phi(z: torch.Tensor) -> torch.Tensor:
    return -0.5 * z * z - _LOG_SQRT_2PI


class TruncatedNormal(D.Distribution):
    """Independent normal distributions ``N(loc, scale^2)`` conditioned on ``[low, high]^d``.

    Args:
        loc, scale: ``batch + (d,)``, the untruncated normal's mean and standard deviation (``scale > 0``).
        low, high: the interval's bounds (``high > low``).

    ``log_prob`` and ``entropy`` sum over the last dimension (an event of ``d`` values); ``mean`` (also the
    ``deterministic_sample``) is the truncated distribution's, differentiable in ``loc`` and ``scale``.
    It computes in float64 and returns ``loc``'s dtype; ``sample`` draws by the inverse CDF and is not
    reparametrised.
    """

    arg_constraints = {"loc": D.constraints.real, "scale": D.constraints.positive}
    has_rsample = False

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, low: float = -1.0, high: float = 1.0) -> None:
        if not high > low:
            raise ValueError(f"TruncatedNormal needs high > low; got low={low}, high={high}")
        self.loc, self.scale = torch.broadcast_tensors(loc, scale)
        self.low, self.high = float(low), float(high)
        # in float64: far past a bound log Phi is large (-1.7e7 at 5,820 scales) and its differences need the digits
        self._loc, self._scale = self.loc.double(), self.scale.double()
        a, b = (self.low - self._loc) / self._scale, (self.high - self._loc) / self._scale
        # Phi(b) - Phi(a) = Phi(-a) - Phi(-b): the reflected interval [lo, hi] lies mostly below 0, where Phi is small
        # and exact (no difference of two numbers near 1)
        self._flip = (a + b) > 0
        self._lo, self._hi = torch.where(self._flip, -b, a), torch.where(self._flip, -a, b)
        self._log_phi_lo, self._log_phi_hi = log_ndtr(self._lo), log_ndtr(self._hi)
        self._log_z = self._log_phi_hi + torch.log1p(-torch.exp(self._log_phi_lo - self._log_phi_hi))
        super().__init__(self.loc.shape[:-1], self.loc.shape[-1:], validate_args=False)

    @property
    def support(self):
        return D.constraints.independent(D.constraints.interval(self.low, self.high), 1)

    def _density_at_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """phi(lo) / Z and phi(hi) / Z of the reflected standard interval."""
        return (_log_phi(self._lo) - self._log_z).exp(), (_log_phi(self._hi) - self._log_z).exp()

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        z = (value.double() - self._loc) / self._scale
        return (_log_phi(z) - self._scale.log() - self._log_z).sum(-1).to(self.loc.dtype)

    def entropy(self) -> torch.Tensor:
        d_lo, d_hi = self._density_at_bounds()
        per = _LOG_SQRT_2PI + 0.5 + self._scale.log() + self._log_z + 0.5 * (self._lo * d_lo - self._hi * d_hi)
        return per.sum(-1).to(self.loc.dtype)

    @property
    def mean(self) -> torch.Tensor:
        d_lo, d_hi = self._density_at_bounds()
        std = d_lo - d_hi  # E[Z | lo < Z < hi] of the reflected standard normal
        mean = self._loc + self._scale * torch.where(self._flip, -std, std)
        return mean.clamp(self.low, self.high).to(self.loc.dtype)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mean

    def sample(self, sample_shape=torch.Size()) -> torch.Tensor:
        shape = self._extended_shape(sample_shape)
        with torch.no_grad():
            lo, log_lo, log_hi = (t.expand(shape) for t in (self._lo, self._log_phi_lo, self._log_phi_hi))
            u = torch.rand(shape, dtype=torch.float64, device=self.loc.device)
            ratio = (log_lo - log_hi).exp()  # Phi(lo) / Phi(hi), below 1
            log_p = log_hi + (ratio + u * (1 - ratio)).log()  # log of Phi(lo) + u (Phi(hi) - Phi(lo))
            z = ndtri(log_p.exp())
            deep = log_p < -700  # exp underflows: solve log Phi(z) = log_p by Newton's method
            if deep.any():
                w = -(-2 * log_p[deep]).sqrt()
                for _ in range(_NEWTON):
                    w = w - (log_ndtr(w) - log_p[deep]) * (log_ndtr(w) - _log_phi(w)).exp()
                z[deep] = torch.maximum(w, lo[deep])
            z = torch.where(self._flip.expand(shape), -z, z)
            x = self._loc + self._scale * z
            return x.clamp(self.low, self.high).to(self.loc.dtype)
