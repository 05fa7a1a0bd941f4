"""Residual SAC with the TD3+BC-style anchor of seed 004, Eq. 6.

    L_actor = lambda * E_s[alpha log pi(a|s) - min_i Q_i(s, a)] + beta_BC(t) * E_demo[tanh^2(mu(s))]
    lambda  = alpha_n / E|Q(s, a)|   (detached; alpha_n = 2.5)

The actor is a residual policy on a frozen base (``racer.models.make_residual_actor``):
a = base(s) + delta * r. ``mu`` is the residual's pre-tanh mean (the ``"loc"``
head): the anchor pulls the residual toward zero, i.e. toward the base, on
demonstration states, and never touches the log-std head. ``beta_BC`` decays
linearly (:class:`LinearDecay`, 100 -> 0 over 400k steps by default) with the
step the trainer sets (:meth:`ResidualSACLoss.set_step`).

Keys: SACLoss's, plus ``"demo_observation"`` (same batch shape as
``"observation"``): observations sampled from the demonstrations. Without it
the anchor term is 0. The output adds ``"lambda"``, ``"beta_bc"`` and
``"loss_anchor"`` (the anchor's value, already inside ``"loss_actor"``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives.sac import ExplorationType, compute_rsample_log_prob, set_exploration_type

from racer.keys import DEMO_OBSERVATION
from racer.losses.sac import SACLoss
from racer.losses.schedules import LinearDecay


class ResidualSACLoss(SACLoss):
    """SACLoss (seed defaults) with Eq. 6's scaled actor term and mean-only anchor.

    Args:
        actor: a residual actor from ``racer.models.make_residual_actor``.
        critic: one Q network (twin copies are trained).
        alpha_n: the TD3+BC scale (2.5).
        beta: the anchor's schedule.
        **kwargs: passed to :class:`racer.losses.SACLoss` (gamma, ...); the temperature
            defaults to a fixed 0.02 (Table 4) since the residual's scale delta
            makes the automatic -dim(A) entropy target inappropriate.
    """

    def __init__(
        self,
        actor: ProbabilisticActor,
        critic: ValueOperator,
        *,
        alpha_n: float = 2.5,
        beta: LinearDecay | None = None,
        **kwargs,
    ) -> None:
        kwargs.setdefault("alpha_init", 0.02)  # Table 4: a fixed 0.02 for the residual policy
        kwargs.setdefault("fixed_alpha", True)
        super().__init__(actor, critic, **kwargs)
        self.alpha_n = alpha_n
        self.beta = beta or LinearDecay()
        self.step = 0
        self._last: dict[str, torch.Tensor] = {}
        # beta as a tensor for a compiled forward, which must not specialise on the step (not in the state dict)
        self.register_buffer("_beta_t", torch.tensor(self.beta(0)), persistent=False)
        self._anchor_on = self.beta(0) > 0

    def set_step(self, step: int) -> None:
        """The environment step the anchor's schedule reads."""
        self.step = int(step)
        self._beta_t.fill_(self.beta(self.step))
        self._anchor_on = self.beta(self.step) > 0

    def compile_key(self) -> bool:
        """What a compiled forward is traced for besides the batch's keys: whether the anchor is on (beta > 0)."""
        return self._anchor_on

    def _residual_heads(self):
        # actor = ProbabilisticActor(TensorDictSequential(base, heads), prob-module)
        return self.actor_network.module[0][1]

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        compiling = torch.compiler.is_compiling()
        # compiled: beta is a tensor input and the branch a flag (SACUpdate retraces when compile_key() changes);
        # eager: the Python float, as always
        beta = self._beta_t if compiling else self.beta(self.step)
        anchor_on = self._anchor_on if compiling else beta > 0
        demo = tensordict.get(DEMO_OBSERVATION, None)
        with set_exploration_type(ExplorationType.RANDOM), self.actor_network_params.to_module(self.actor_network):
            dist = self.actor_network.get_dist(tensordict)
            action, log_prob = compute_rsample_log_prob(dist)
            anchor = torch.zeros((), device=log_prob.device)
            if demo is not None and anchor_on:
                demo_td = TensorDict({"observation": demo}, batch_size=demo.shape[:-1])
                loc = self._residual_heads()(demo_td).get("loc")
                anchor = torch.tanh(loc).pow(2).sum(-1).mean()
        td_q = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        td_q.set(self.tensor_keys.action, action)
        td_q = self._vmap_qnetworkN0(td_q, self._cached_detached_qvalue_params)
        min_q = td_q.get(self.tensor_keys.state_action_value).min(0)[0].squeeze(-1)
        lam = (self.alpha_n / min_q.abs().mean().clamp(min=1e-6)).detach()
        loss = lam * (self._alpha * log_prob - min_q).mean() + beta * anchor
        beta_bc = beta.detach().clone() if compiling else torch.tensor(beta)
        self._last = {"lambda": lam, "beta_bc": beta_bc, "loss_anchor": anchor.detach()}
        return loss, {"log_prob": log_prob.detach()}

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = super().forward(tensordict)
        for key, value in self._last.items():
            out.set(key, value)
        return out
