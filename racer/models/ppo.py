"""PPO's actor and value networks, with the action distribution as a choice (seed 003).

    actor = make_ppo_actor(obs_dim=32, act_dim=1, distribution="beta")
    value = make_value(obs_dim=32)

Keys: the actor reads ``"observation"`` (``batch + (obs_dim,)``), or a camera policy (``image_shape`` given)
``"image"`` (``batch + image_shape``, seed 003's CNN of :mod:`racer.models.cnn`), and writes its
distribution's two parameters, ``"action"`` (``batch + (act_dim,)``) and
``"action_log_prob"`` (``batch``, summed over the action's dimensions); the
value network writes ``"state_value"`` (``batch + (1,)``).

A camera actor made with ``share_features=True`` also writes its CNN's output, ``"features"`` (``batch +
(512,)``); :func:`make_shared_value` gives the value head that reads them (the loss's critic: the CNN runs once
for both terms of a minibatch and the value loss trains it too, as SB3's CnnPolicy shares its features
extractor) and the whole value network ``"image"`` -> ``"state_value"`` through the actor's CNN (for GAE).

:data:`DISTRIBUTIONS` (``model.distribution``), each on a trunk (LayerNorm MLP)
and one linear layer giving two parameters per action dimension:

- ``normal``: a Gaussian, mean and log-std (clamped to [-5, 2]); samples are
  not bounded: the driving aids clamp the command to [-1, 1], the log-prob is
  the unclipped sample's (seed 003's Gaussian, with its bias at the bounds);
- ``tanh_normal``: the Gaussian squashed by tanh into [-1, 1] (TorchRL's
  TanhNormal, as SAC's actor; entropy by Monte-Carlo);
- ``truncated_normal``: :class:`racer.models.truncated_normal.TruncatedNormal` on [-1, 1], mean and log-std
  of the untruncated Gaussian (exact however far past a bound the mean lies, where TorchRL's is not);
- ``beta``: :class:`IntervalBeta`, a Beta on [0, 1] mapped to [-1, 1], with
  concentrations ``softplus(x) + 1`` (above 1: unimodal); entropy and
  log-prob in closed form.

Deterministic actions (evaluation laps) are each distribution's
``deterministic_sample``: the mean of normal and truncated_normal, the mode
of beta, tanh of the mean for tanh_normal.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import distributions as D
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator

from racer.keys import ACTION, FEATURES, IMAGE, OBSERVATION
from racer.models.cnn import CnnEncoder
from racer.models.layers import HIDDEN, mlp, trunk
from racer.models.truncated_normal import TruncatedNormal

__all__ = ["DISTRIBUTIONS", "IntervalBeta", "ParamHead", "make_ppo_actor", "make_shared_value", "make_value"]

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
_EPS = 1e-6  # how close to a bound a Beta sample's log-prob is taken


class IntervalBeta(D.Distribution):
    """Independent Beta distributions over ``[low, high]^d``: ``low + (high - low) * Beta(c1, c0)``.

    Args:
        concentration1, concentration0: ``batch + (d,)`` (alpha and beta of the Beta on [0, 1]).
        low, high: the interval's bounds.

    ``log_prob`` and ``entropy`` sum over the last dimension (an event of ``d`` values) and include the
    interval's Jacobian, ``-d log(high - low)`` and ``+d log(high - low)``.
    """

    arg_constraints = {"concentration1": D.constraints.positive, "concentration0": D.constraints.positive}
    has_rsample = True

    def __init__(self, concentration1: torch.Tensor, concentration0: torch.Tensor, low: float = -1.0,
                 high: float = 1.0) -> None:  # fmt: skip
        if not high > low:
            raise ValueError(f"IntervalBeta needs high > low; got low={low}, high={high}")
        self.beta = D.Beta(concentration1, concentration0)
        self.low, self.width = float(low), float(high - low)
        super().__init__(concentration1.shape[:-1], concentration1.shape[-1:], validate_args=False)

    @property
    def concentration1(self) -> torch.Tensor:
        return self.beta.concentration1

    @property
    def concentration0(self) -> torch.Tensor:
        return self.beta.concentration0

    @property
    def support(self):
        return D.constraints.independent(D.constraints.interval(self.low, self.low + self.width), 1)

    def rsample(self, sample_shape=torch.Size()) -> torch.Tensor:
        return self.low + self.width * self.beta.rsample(sample_shape)

    def sample(self, sample_shape=torch.Size()) -> torch.Tensor:
        with torch.no_grad():
            return self.rsample(sample_shape)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        unit = ((value - self.low) / self.width).clamp(_EPS, 1 - _EPS)
        return (self.beta.log_prob(unit) - math.log(self.width)).sum(-1)

    def entropy(self) -> torch.Tensor:
        return (self.beta.entropy() + math.log(self.width)).sum(-1)

    @property
    def mean(self) -> torch.Tensor:
        return self.low + self.width * self.beta.mean

    @property
    def mode(self) -> torch.Tensor:
        c1, c0 = self.concentration1, self.concentration0  # both > 1 from ParamHead: the mode is interior
        return self.low + self.width * (c1 - 1) / (c1 + c0 - 2).clamp_min(_EPS)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.mode


#: model.distribution -> (TorchRL distribution class, its fixed keyword arguments, the parameter keys)
DISTRIBUTIONS: dict[str, tuple[type, dict, tuple[str, str]]] = {
    "normal": (IndependentNormal, {"tanh_loc": False}, ("loc", "scale")),
    "tanh_normal": (TanhNormal, {"low": -1.0, "high": 1.0}, ("loc", "scale")),
    "truncated_normal": (TruncatedNormal, {"low": -1.0, "high": 1.0}, ("loc", "scale")),
    "beta": (IntervalBeta, {"low": -1.0, "high": 1.0}, ("concentration1", "concentration0")),
}


class ParamHead(nn.Module):
    """Body -> two parameters per action dimension: (mean, std = exp(clamped log-std)) for the Gaussian
    family, (softplus + 1, softplus + 1) for beta. The body is an MLP trunk on the observation (LayerNorm and
    ReLU on its ``hidden[-1]`` outputs), or with ``image_shape`` seed 003's CNN (its 512 features straight into
    the output layer, as the seed has it). With ``features`` the body's output is returned third."""

    def __init__(self, obs_dim: int, act_dim: int, distribution: str, hidden: tuple[int, ...] = HIDDEN,
                 image_shape: tuple[int, int, int] | None = None, cnn_norm: str = "group",
                 features: bool = False) -> None:  # fmt: skip
        super().__init__()
        if distribution not in DISTRIBUTIONS:
            raise ValueError(f"model.distribution={distribution!r}: choose one of {sorted(DISTRIBUTIONS)}")
        self.beta = distribution == "beta"
        self.features = features
        self.trunk = trunk(obs_dim, hidden) if image_shape is None else CnnEncoder(image_shape, norm=cnn_norm)
        width = hidden[-1] if image_shape is None else self.trunk.features
        self.out = nn.Linear(width, 2 * act_dim)
        nn.init.orthogonal_(self.out.weight, gain=0.01)  # a near-constant first policy: centred, std 1
        nn.init.zeros_(self.out.bias)

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, ...]:
        body = self.trunk(observation)
        a, b = self.out(body).chunk(2, dim=-1)
        params = (F.softplus(a) + 1.0, F.softplus(b) + 1.0) if self.beta else (a, b.clamp(LOG_STD_MIN, LOG_STD_MAX).exp())
        return (*params, body) if self.features else params


def make_ppo_actor(obs_dim: int = 32, act_dim: int = 2, distribution: str = "beta", hidden: tuple[int, ...] = HIDDEN,
                   image_shape: tuple[int, int, int] | None = None, cnn_norm: str = "group",
                   share_features: bool = False) -> ProbabilisticActor:  # fmt: skip
    """PPO's actor: ``"observation"`` (or with ``image_shape`` ``"image"``) -> :data:`DISTRIBUTIONS`
    ``[distribution]`` -> ``"action"`` and its log-prob (``"action_log_prob"``); with ``share_features`` (a
    camera actor) also its CNN's ``"features"``, for :func:`make_shared_value`."""
    if share_features and image_shape is None:
        raise ValueError("model.share_cnn=true: only a camera policy (transforms.image=true) has a CNN to share "
                         "with its value network")  # fmt: skip
    head = ParamHead(obs_dim, act_dim, distribution, hidden, image_shape, cnn_norm, features=share_features)
    cls, kwargs, keys = DISTRIBUTIONS[distribution]
    out_keys = list(keys) + ([FEATURES] if share_features else [])
    return ProbabilisticActor(
        TensorDictModule(head, in_keys=[OBSERVATION if image_shape is None else IMAGE], out_keys=out_keys),
        in_keys=list(keys),
        out_keys=[ACTION],
        spec=Bounded(-1.0, 1.0, shape=(act_dim,)),
        distribution_class=cls,
        distribution_kwargs=dict(kwargs),
        return_log_prob=True,
    )


def make_value(obs_dim: int = 32, hidden: tuple[int, ...] = HIDDEN, image_shape: tuple[int, int, int] | None = None,
               cnn_norm: str = "group") -> ValueOperator:  # fmt: skip
    """The state-value network ``"observation"`` -> ``"state_value"`` (``batch + (1,)``); with ``image_shape``
    ``"image"`` through its own CNN (:mod:`racer.models.cnn`) and one linear layer."""
    if image_shape is None:
        return ValueOperator(mlp(obs_dim, 1, hidden), in_keys=[OBSERVATION])
    encoder = CnnEncoder(image_shape, norm=cnn_norm)
    return ValueOperator(nn.Sequential(encoder, nn.Linear(encoder.features, 1)), in_keys=[IMAGE])


def make_shared_value(actor: ProbabilisticActor) -> tuple[ValueOperator, TensorDictSequential]:
    """The value network of a camera ``actor`` made with ``share_features=True``: its head, one linear layer
    ``"features"`` -> ``"state_value"`` (the loss's critic, reading the features the actor's pass of the same
    minibatch wrote), and the whole network ``"image"`` -> ``"state_value"`` through the actor's CNN (GAE's; it
    writes no ``"features"``).

    Raises:
        ValueError: the actor does not write its features.
    """
    head_module = actor.module[0].module
    if not getattr(head_module, "features", False):
        raise ValueError("make_shared_value needs a camera actor of make_ppo_actor(..., share_features=True)")
    encoder = head_module.trunk
    head = ValueOperator(nn.Linear(encoder.features, 1), in_keys=[FEATURES])
    whole = TensorDictSequential(TensorDictModule(encoder, in_keys=[IMAGE], out_keys=[FEATURES]), head,
                                 selected_out_keys=["state_value"])  # fmt: skip
    return head, whole
