"""DAgger's critical-state selection of DA-RB (seed 000): which learner-visited states to keep.

    S_c = { s : H(s, pi, pi*) > alpha * max_s H(s, pi, pi*) }

with the criterion H the absolute error of the learner's action against the
teacher's relabelled action, either on the brake alone (``"brake"``: the brake
the driving aids derive, max(0, -a_ab)) or on all controls (``"all"``: the sum
of absolute errors over steer and accel-brake). Actions are ``batch + (2,)``
in [-1, 1] (steer, accel-brake).

:class:`DAggerLoss` is DAgger's loss module: the expert relabels the
learner-visited states and the student regresses the labels with Eq. 7
(:func:`racer.losses.bc.corner_weighted_loss`), optionally on the batch's
critical states only. The DAgger loop (drive, relabel, aggregate, retrain)
stays in :class:`racer.training.imitation.ImitationTrainer`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.envs.utils import set_exploration_type
from torchrl.objectives import LossModule

from racer.keys import ACTION, EXPERT_PASS, LEARNER_ACTION, OBSERVATION
from racer.losses.bc import (TRAFFIC_RANGE, check_pass_value, check_speed_weight, check_traffic_weight,
                             corner_weighted_loss, student_encoding)
from racer.models.student import student_inputs

CRITERIA = ("brake", "all")


def selection_criterion(learner: torch.Tensor, teacher: torch.Tensor, criterion: str = "brake") -> torch.Tensor:
    """H per state, shape ``batch``."""
    _check_criterion(criterion)
    if criterion == "brake":
        return ((-learner[..., 1]).clamp(min=0) - (-teacher[..., 1]).clamp(min=0)).abs()
    return (learner - teacher).abs().sum(-1)


def critical_states(
    learner: torch.Tensor, teacher: torch.Tensor, alpha: float = 0.5, criterion: str = "brake"
) -> torch.Tensor:
    """Boolean mask (shape ``batch``) of the states whose criterion exceeds ``alpha`` times its maximum."""
    _check_alpha(alpha)
    h = selection_criterion(learner, teacher, criterion)
    top = h.max()
    if top <= 0:
        return torch.zeros_like(h, dtype=torch.bool)  # the learner agrees with the teacher everywhere
    return h > alpha * top


def check_pass_weight(student: nn.Module, pass_weight: float) -> None:
    """:func:`racer.losses.bc.check_pass_value`, and refuse a pass weight for a student without a head per pass
    decision (or a branched student without one, whose classifier would then never learn)."""
    check_pass_value(pass_weight)
    branched = getattr(student, "branched", False)
    if pass_weight > 0 and not branched:
        raise ValueError(f"pass_weight={pass_weight}: the student has one action head; give a branched one "
                         "(Student(branched=True), which loss.pass_weight > 0 builds) or pass_weight=0")  # fmt: skip
    if branched and pass_weight == 0:
        raise ValueError("pass_weight=0 for a branched student: its choice of head is learnt from the expert's pass "
                         "decisions; give pass_weight > 0, e.g. 1")  # fmt: skip


def _check_alpha(alpha: float) -> None:
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"alpha={alpha}: DA-RB keeps states above alpha * max with 0 <= alpha < 1")


def _check_criterion(criterion: str) -> None:
    if criterion not in CRITERIA:
        raise ValueError(f"criterion={criterion!r}: choose one of {CRITERIA}")


class DAggerLoss(LossModule):
    """DAgger's loss: the expert relabels learner-visited states, the student regresses the labels (Eq. 7).

        L = mean_{i in S} (1 + k |a*_i^steer|) * || f(s_i) - a*_i ||^2,   a*_i = expert(s_i)

    with S the whole batch, or with ``critical_alpha`` set DA-RB's critical states of the batch
    (:func:`critical_states` of the learner's action against the label, relative to the batch's
    maximum): the other states contribute nothing, and the mean runs over S. On a batch that
    already carries its labels this is :class:`racer.losses.BCLoss` (the same function computes
    both), so one module serves the BC stage on teacher demonstrations too.

    Args:
        student: a module ``observation -> action`` (``racer.models.Student``), the one trained.
        expert: any ``td -> td`` policy writing ``"action"`` from the entries of the td it is
            given, e.g. :class:`racer.teacher.Teacher` (it reads ``("scr", NAME)`` raw fields and
            ``"track_length"``). It is called on a shallow copy, without gradients, in the loss's
            deterministic exploration mode; it is never trained.
        corner_weight: k of Eq. 7 (4).
        steer_noise: sigma of the previous-steer noise applied to each batch's observations in
            training mode (0.15; 0 disables), as :class:`racer.losses.BCLoss`.
        critical_alpha: None (every state counts) or DA-RB's alpha in [0, 1).
        criterion: DA-RB's H, ``"brake"`` or ``"all"`` (see :func:`selection_criterion`).
        traffic_weight: k_t, the extra weight of states near other cars (0; stage-2 students only;
            :func:`racer.losses.bc.corner_weighted_loss`).
        traffic_range: m, the nearest car's distance below which a state weighs more (20).
        pass_weight: > 0 trains a branched student (``Student(branched=True)``) on the expert's pass decisions
            as well: the label's decision picks the head regressed, and its cross-entropy joins with this weight
            (:func:`racer.losses.bc.corner_weighted_loss`); 0: a one-head student, no decisions read.
        speed_weight: > 0 trains a conditional student's speed head with this share of each state's loss (seed
            001's Eq. 2; :func:`racer.losses.bc.corner_weighted_loss`); 0: none.

    Keys in (names settable with :meth:`set_keys`):
        ``"observation"`` (``batch + (obs_dim,)``, the policy's normalised vector), and for a camera student
        (:class:`racer.models.CameraStudent`) its frames, ``("camera", "rgb")`` and ``("camera", "depth")``;
        ``"action"``, the expert's label (``batch + (2,)``, steer and accel-brake in [-1, 1]):
        when absent, :meth:`relabel` writes it into the input td first, from whatever the expert
        reads (raw SCR fields in the server's units: m, km/h, rad), so a label is computed once;
        ``"learner_action"`` (``batch + (2,)``, optional, read only with ``critical_alpha``):
        the action the learner chose in each state; when absent, the student's own prediction
        on the unperturbed observation; ``"expert_pass"`` (``batch``, int: +1 left, -1 right, 0 none; read
        only with ``pass_weight``): the side of the pass the expert had under way when it labelled the state
        (:func:`racer.teacher.traffic.pass_side`, which only the loop that drives the expert can record).

    Keys out: ``"loss_dagger"`` (scalar, differentiable in the student's parameters); with
    ``critical_alpha`` also ``"critical_fraction"`` (scalar, detached: the share of the batch in S).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            observation: the student's input.
            action: the expert's label (the regression target).
            learner_action: the learner's own action, for DA-RB's criterion.
            expert_pass: the expert's pass decision, for ``pass_weight``.
        """

        observation: NestedKey = OBSERVATION
        action: NestedKey = ACTION
        learner_action: NestedKey = LEARNER_ACTION
        expert_pass: NestedKey = EXPERT_PASS

    def __init__(
        self,
        student: nn.Module,
        expert: Callable[[TensorDictBase], TensorDictBase],
        corner_weight: float = 4.0,
        steer_noise: float = 0.15,
        critical_alpha: float | None = None,
        criterion: str = "brake",
        traffic_weight: float = 0.0,
        traffic_range: float = TRAFFIC_RANGE,
        pass_weight: float = 0.0,
        speed_weight: float = 0.0,
    ) -> None:
        super().__init__()
        check_traffic_weight(student, traffic_weight, traffic_range)
        check_pass_weight(student, pass_weight)
        check_speed_weight(student, speed_weight)
        if critical_alpha is not None:
            _check_alpha(critical_alpha)
            _check_criterion(criterion)
        self.student = student
        self.expert = expert
        self.corner_weight = corner_weight
        self.steer_noise = steer_noise
        self.critical_alpha = critical_alpha
        self.criterion = criterion
        self.traffic_weight, self.traffic_range = traffic_weight, traffic_range
        self.pass_weight = pass_weight
        self.speed_weight = speed_weight

    def relabel(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the expert's action for every state of ``tensordict`` under the label key (in place); returns it.

        The expert sees a shallow copy of the whole td (every entry it may read; nothing it writes
        leaks back but the label). Raises ``KeyError`` when the expert fails on the td: a missing
        entry shows as a ``KeyError``, or, since ``td.get`` returns None for a missing key, as an
        ``AttributeError`` or ``TypeError`` inside the expert (chained as the cause).
        """
        try:
            with torch.no_grad(), set_exploration_type(self.deterministic_sampling_mode):
                label = self.expert(tensordict.copy()).get(ACTION, None)
        except (KeyError, AttributeError, TypeError) as err:
            raise KeyError(
                f"DAggerLoss: the expert could not label the batch ({type(err).__name__}: {err}); a batch needs "
                f"its label {self.tensor_keys.action!r} or the entries the expert reads (for racer.teacher.Teacher "
                f"the ('scr', NAME) raw fields and 'track_length')"
            ) from err
        if label is None:
            raise KeyError("DAggerLoss: the expert wrote no 'action' on the td it was given")
        tensordict.set(self.tensor_keys.action, label.detach())
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        if tensordict.get(keys.action, None) is None:
            self.relabel(tensordict)
        obs, target = tensordict.get(keys.observation), tensordict.get(keys.action)
        frames = student_inputs(self.student, tensordict)[1:]
        mask, out = None, {}
        if self.critical_alpha is not None:
            learner = tensordict.get(keys.learner_action, None)
            if learner is None:
                with torch.no_grad():
                    learner = self.student(obs, *frames)
            mask = critical_states(learner, target, self.critical_alpha, self.criterion)
            out["critical_fraction"] = mask.float().mean()
        side = None
        if self.pass_weight > 0:
            side = tensordict.get(keys.expert_pass, None)
            if side is None:
                raise KeyError(f"DAggerLoss(pass_weight={self.pass_weight}): the batch has no {keys.expert_pass!r}, "
                               "the expert's pass decision of each state; record it where the expert drives "
                               "(racer.teacher.traffic.pass_side after each label) or set pass_weight=0")  # fmt: skip
        noise = self.steer_noise if self.training else 0.0
        out["loss_dagger"] = corner_weighted_loss(self.student, obs, target, self.corner_weight, noise, mask,
                                                  self.traffic_weight, student_encoding(self.student),
                                                  self.traffic_range, pass_side=side, pass_weight=self.pass_weight,
                                                  speed_weight=self.speed_weight, frames=frames)  # fmt: skip
        return TensorDict(out, batch_size=[])
