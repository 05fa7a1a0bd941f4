"""Behavioural cloning with corner weighting (seed 004, Eq. 7) and previous-steer noise.

    L_BC = mean_i (1 + k |a_i^steer|) * (1 + k_t c_i) * || f(s_i) - a_i ||^2,   k = 4

with the traffic factor ``1 + k_t c_i`` racer's own addition for stage 2
(``k_t = 0``, Eq. 7 itself, by default): ``c_i = max(0, 1 - d_i / r)`` with
``d_i`` the nearest opponent's distance (m, from the observation's 36 sectors)
and ``r`` the ``traffic_range`` (:data:`TRAFFIC_RANGE`, 20 m, unless set), so the rare states close to other cars
weigh up to ``1 + k_t`` times as much as a car alone.

Keys: ``"observation"`` (``batch + (obs_dim,)``), a camera student's frames (its ``in_keys``: ``("camera",
"rgb")``, ``("camera", "depth")``) and the teacher's ``"action"`` (``batch + (2,)``). In training mode each batch's observations
pass through :func:`racer.transforms.perturb_prev_steer` first, the code the
environment's :class:`racer.transforms.PrevSteerNoise` uses, so the dataset and the environment cannot drift apart.
Output: ``"loss_bc"`` (scalar). :func:`corner_weighted_loss` is the math,
shared with :class:`racer.losses.DAggerLoss` (the same Eq. 7 on
expert-relabelled learner states).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule

from racer.keys import ACTION, OBSERVATION
from racer.models.conditional import SPEED_INDEX
from racer.models.student import branch_action, student_inputs
from racer.transforms.observation import SIZES, opponent_distance
from racer.transforms.steer_noise import perturb_prev_steer

TRAFFIC_RANGE = 20.0  # m, the nearest opponent's distance below which a state weighs more (traffic_weight)


def traffic_closeness(observation: torch.Tensor, encoding: str = "linear",
                      traffic_range: float = TRAFFIC_RANGE) -> torch.Tensor:  # fmt: skip
    """``max(0, 1 - d / traffic_range)`` per state (shape ``batch``), ``d`` the nearest opponent's distance in m
    read from a stage-2 observation's 36 sectors (``batch + (obs_dim,)``, sectors at 32..67 under ``encoding``:
    :func:`racer.transforms.observation.opponent_distance`)."""
    distance = opponent_distance(observation[..., SIZES[1] : SIZES[2]], encoding)
    return (1.0 - distance.min(-1).values / traffic_range).clamp(min=0.0)


def student_encoding(student: nn.Module) -> str:
    """How the student's observation carries the opponent sectors (its ``observation`` layout's; a network
    without one: Table 1's ``"linear"``)."""
    layout = getattr(student, "observation", None)
    return layout.opponent_encoding if layout is not None else "linear"


def check_traffic_values(traffic_weight: float, traffic_range: float = TRAFFIC_RANGE) -> None:
    """Refuse a negative traffic weight and a range that is not a positive distance within the sensors' 200 m
    (the checks that need no student: a config's, before any car drives)."""
    if not 0 < traffic_range <= 200:
        raise ValueError(f"traffic_range={traffic_range}: give the distance (m) below which states near other cars "
                         "weigh more, in (0, 200], e.g. 20")  # fmt: skip
    if traffic_weight < 0:
        raise ValueError(f"traffic_weight={traffic_weight}: the weight of states near other cars is >= 0")


def check_speed_weight(student: nn.Module | None, speed_weight: float) -> None:
    """Refuse a speed weight outside [0, 1), and one > 0 for a student without a speed head (None: the
    config's check, before any student exists)."""
    if not 0.0 <= speed_weight < 1.0:
        raise ValueError(f"speed_weight={speed_weight}: give the speed head's share of the loss, in [0, 1)")
    if student is not None and speed_weight > 0 and getattr(student, "conditional", None) is None:
        raise ValueError(f"speed_weight={speed_weight}: the student has no speed head; give a conditional one "
                         "(model=cil_branched|cil_early|cil_late) or speed_weight=0")  # fmt: skip


def check_pass_value(pass_weight: float) -> None:
    """Refuse a negative weight of the pass decisions' cross-entropy (the check that needs no student: a
    config's, before any car drives)."""
    if pass_weight < 0:
        raise ValueError(f"pass_weight={pass_weight}: give the weight of the pass decisions' cross-entropy, >= 0 "
                         "(0: a one-head student)")  # fmt: skip


def check_traffic_weight(student: nn.Module, traffic_weight: float, traffic_range: float = TRAFFIC_RANGE) -> None:
    """:func:`check_traffic_values`, and refuse a traffic weight the student's observation cannot carry (no
    opponent sectors: stage 1)."""
    check_traffic_values(traffic_weight, traffic_range)
    stage = getattr(getattr(student, "observation", None), "stage", 2)
    if traffic_weight > 0 and stage != 2:
        raise ValueError(f"traffic_weight={traffic_weight}: the student reads stage {stage}, which has no "
                         "opponent sectors; set transforms.stage=2 or traffic_weight=0")  # fmt: skip


def corner_weighted_loss(
    student: nn.Module,
    observation: torch.Tensor,
    target: torch.Tensor,
    corner_weight: float = 4.0,
    steer_noise: float = 0.0,
    mask: torch.Tensor | None = None,
    traffic_weight: float = 0.0,
    opponent_encoding: str = "linear",
    traffic_range: float = TRAFFIC_RANGE,
    *,
    pass_side: torch.Tensor | None = None,
    pass_weight: float = 0.0,
    speed_weight: float = 0.0,
    frames: tuple[torch.Tensor, ...] = (),
) -> torch.Tensor:
    """Eq. 7, the scalar mean_i (1 + k |a_i^steer|) * (1 + k_t c_i) * || f(s_i) - a_i ||^2.

    ``observation`` is ``batch + (obs_dim,)``, ``target`` (a) ``batch + (2,)``; ``steer_noise`` > 0
    perturbs the observations' previous steer first (callers pass 0 outside training).
    ``traffic_weight`` (k_t) > 0 reads c_i (:func:`traffic_closeness`) from a stage-2 observation whose sectors
    are under ``opponent_encoding``, within ``traffic_range`` m. ``mask``
    (boolean, ``batch``) restricts the mean to the states it marks: the others contribute nothing, and
    with none marked the loss is 0 (still part of the graph).

    ``pass_side`` (``batch``, the expert's pass decision: +1 left, -1 right, 0 none) trains a branched student
    (:meth:`racer.models.Student.heads`): f(s_i) is the action of the label's decision, and each state adds
    ``pass_weight * (1 + k_t c_i) * CE(logits_i, decision_i)``, the decision's cross-entropy weighted as near
    other cars.
    ``speed_weight`` (w) > 0 trains a conditional student's speed head too (:meth:`racer.models.Student.speed`),
    seed 001's Eq. 2 with Eq. 7 as its action term: each state's loss is ``(1 - w) * Eq. 7 + w * |v^_i - v_i|``,
    ``v_i`` the observation's speedX (index 19).
    ``frames`` are what a camera student (:class:`racer.models.CameraStudent`) reads besides the observation,
    in its ``in_keys``' order: f(s_i) is then ``student(observation, *frames)``.
    """
    if steer_noise > 0:
        observation = perturb_prev_steer(observation, steer_noise)
    near = 1.0
    if traffic_weight > 0:
        near = 1.0 + traffic_weight * traffic_closeness(observation, opponent_encoding, traffic_range)
    weight = (1.0 + corner_weight * target[..., 0].abs()) * near
    if pass_side is None:
        per_state = weight * (student(observation, *frames) - target).pow(2).sum(-1)
    else:
        decision = pass_side.long().reshape(target.shape[:-1]) + 1
        logits, actions = student.heads(observation)
        per_state = weight * (branch_action(actions, decision) - target).pow(2).sum(-1)
        per_state = per_state + pass_weight * near * F.cross_entropy(logits.flatten(0, -2), decision.flatten(),
                                                                     reduction="none").reshape(decision.shape)
    if speed_weight > 0:
        speed_error = (student.speed(observation) - observation[..., SPEED_INDEX]).abs()
        per_state = (1.0 - speed_weight) * per_state + speed_weight * speed_error
    if mask is None:
        return per_state.mean()
    return torch.where(mask, per_state, torch.zeros_like(per_state)).sum() / mask.sum().clamp(min=1)


class BCLoss(LossModule):
    """Corner-weighted regression of the teacher's action.

    Args:
        student: a module ``observation -> action`` (``racer.models.Student``).
        corner_weight: k of Eq. 7 (4).
        steer_noise: sigma of the previous-steer noise (0.15; 0 disables).
        traffic_weight: k_t, the extra weight of states near other cars (0; stage-2 students only).
        traffic_range: m, the nearest car's distance below which a state weighs more (:data:`TRAFFIC_RANGE`).
    """

    def __init__(self, student: nn.Module, corner_weight: float = 4.0, steer_noise: float = 0.15,
                 traffic_weight: float = 0.0, traffic_range: float = TRAFFIC_RANGE) -> None:  # fmt: skip
        super().__init__()
        check_traffic_weight(student, traffic_weight, traffic_range)
        self.student = student
        self.corner_weight = corner_weight
        self.steer_noise = steer_noise
        self.traffic_weight, self.traffic_range = traffic_weight, traffic_range

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        noise = self.steer_noise if self.training else 0.0
        loss = corner_weighted_loss(
            self.student, tensordict.get(OBSERVATION), tensordict.get(ACTION), self.corner_weight, noise, None,
            self.traffic_weight, student_encoding(self.student), self.traffic_range,
            frames=student_inputs(self.student, tensordict)[1:],
        )
        return TensorDict({"loss_bc": loss}, batch_size=[])
