"""The residual policy of seed 004, Eq. 5: a = base(s) + delta * r, r ~ TanhNormal over [-1, 1]^2.

The base is a frozen network (``"observation"`` -> ``"base_action"``, no
gradients); the residual's trunk and heads are the SAC actor's. The clip of
Eq. 5 to [-1, 1] is the driving aids' (they clamp every action), so the
distribution stays invertible and its log-probability exact:
log p(a) = log p_r((a - base) / delta) - sum(log delta).
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import distributions as D
from torchrl.modules import ProbabilisticActor, TanhNormal

from racer.keys import BASE_ACTION, OBSERVATION
from racer.models.actor_critic import ACTION_DIM, GaussianHeads, action_spec, frozen
from racer.models.student import HIDDEN, ResidualHead, Student

DELTA = (0.15, 0.50)  # steer, accel-brake
INITIAL_LOG_STD = -1.0  # pre-tanh std 0.37 of the untrained residual: +-0.05 steer, +-0.17 accel-brake typical


class ResidualTanhNormal(D.TransformedDistribution):
    """TanhNormal(loc, scale) on [-1, 1], shifted by ``base`` and scaled by ``delta``."""

    arg_constraints: dict = {}

    def __init__(self, loc: torch.Tensor, scale: torch.Tensor, base: torch.Tensor, delta) -> None:
        self.residual = TanhNormal(loc, scale, low=-1.0, high=1.0)
        self.base = base
        self.delta = torch.as_tensor(delta, dtype=loc.dtype)
        super().__init__(self.residual, [D.AffineTransform(base, self.delta, event_dim=1)], validate_args=False)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.base + self.delta * self.residual.deterministic_sample

    @property
    def mode(self) -> torch.Tensor:
        return self.deterministic_sample

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        r = (value - self.base) / self.delta
        return self.residual.log_prob(r) - self.delta.log().sum()


def make_residual_actor(
    base: TensorDictModule, obs_dim: int = 32, delta=DELTA, hidden: tuple[int, ...] = HIDDEN
) -> ProbabilisticActor:
    """A residual SAC actor over a frozen ``base`` (``"observation"`` -> ``"base_action"``).

    The residual starts as pi_R = 0 with a modest spread: its mean head is zero
    (weights and bias), so the deterministic policy is exactly the base before
    learning, and its log-std head puts out ``INITIAL_LOG_STD`` everywhere.
    """
    net = GaussianHeads(obs_dim, ACTION_DIM, hidden)
    with torch.no_grad():
        for layer, bias in ((net.loc, 0.0), (net.log_std, INITIAL_LOG_STD)):
            layer.weight.zero_()
            layer.bias.fill_(bias)
    heads = TensorDictModule(net, in_keys=[OBSERVATION], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        TensorDictSequential(frozen(base), heads),
        in_keys={"loc": "loc", "scale": "scale", "base": BASE_ACTION},
        spec=action_spec(),
        distribution_class=ResidualTanhNormal,
        distribution_kwargs={"delta": tuple(delta)},
        return_log_prob=False,
    )


def student_base(model: torch.nn.Module) -> TensorDictModule:
    """Wrap a student network (``racer.models.Student``) as the frozen base module."""
    return TensorDictModule(model, in_keys=[OBSERVATION], out_keys=[BASE_ACTION])


def residual_student(actor: ProbabilisticActor, delta) -> Student:
    """The deterministic policy of a residual ``actor`` (:func:`make_residual_actor` on a :func:`student_base`, with
    the weights it acts with) as one :class:`racer.models.Student`: a copy of its base carrying the residual's mean,
    base(s) + delta * tanh(mu(s)), which ``Student.save`` writes and ``racer.evaluate policy=checkpoint`` drives."""
    base, heads = actor.module[0][0].module, actor.module[0][1].module
    if not isinstance(base, Student):
        raise ValueError(f"the residual's base is a {type(base).__name__}, not a Student: only a student's residual "
                         "is one network")  # fmt: skip
    head = ResidualHead(base.obs_dim, heads.hidden, delta)
    head.trunk.load_state_dict(heads.trunk.state_dict())
    head.loc.load_state_dict(heads.loc.state_dict())
    student = Student(base.observation, base.hidden, base.aids, head, branched=base.branched)
    student.net.load_state_dict(base._plain_state_dict())
    return student.eval()
