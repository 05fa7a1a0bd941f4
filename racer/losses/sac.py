"""SAC as seed 004 configures it (Table 4), on TorchRL's SACLoss.

Keys (TorchRL's): ``"observation"``, ``"action"``, ``("next", "observation")``,
``("next", "reward")``, ``("next", "done")``, ``("next", "terminated")``.
Twin Q networks, automatic entropy with target -dim(A), gamma 0.99; targets
follow by soft updates with tau 0.005 (:func:`soft_update`).
"""

from __future__ import annotations

from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import SACLoss as _TorchRLSACLoss
from torchrl.objectives import SoftUpdate

GAMMA = 0.99
TAU = 0.005


class SACLoss(_TorchRLSACLoss):
    """TorchRL's SACLoss with seed 004's defaults.

    Args:
        actor: a TanhNormal ProbabilisticActor (``racer.models.make_actor``).
        critic: one Q network (``racer.models.make_critic``); two copies are trained.
        gamma: discount (0.99).
        alpha_init: initial entropy temperature; ``fixed_alpha`` keeps it
            (seed 004's residual runs use a fixed 0.02).
        **kwargs: passed to TorchRL's SACLoss.

    The entropy target is "auto" = -dim(A) = -2.
    """

    def __init__(
        self,
        actor: ProbabilisticActor,
        critic: ValueOperator,
        *,
        gamma: float = GAMMA,
        alpha_init: float = 1.0,
        fixed_alpha: bool = False,
        **kwargs,
    ) -> None:
        kwargs.setdefault("num_qvalue_nets", 2)
        kwargs.setdefault("target_entropy", "auto")
        kwargs.setdefault("loss_function", "l2")
        super().__init__(actor, critic, alpha_init=alpha_init, fixed_alpha=fixed_alpha, **kwargs)
        self.make_value_estimator(gamma=gamma)


def soft_update(loss: _TorchRLSACLoss, tau: float = TAU) -> SoftUpdate:
    """Polyak averaging of the target critics; call ``.step()`` after each optimiser step."""
    return SoftUpdate(loss, tau=tau)
