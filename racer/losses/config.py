"""The ``loss`` group's schemas: one dataclass per loss module of :mod:`racer.losses`, and the training
loop each belongs to.

    OFF_POLICY  sac, residual_sac        (racer.training.off_policy)
    ON_POLICY   ppo                      (racer.training.on_policy)
    IMITATION   bc, dagger, da_rb, dart, smile   (racer.training.imitation)

:data:`LOSSES` holds each option's defaults, as ``conf/loss/NAME`` composes them (``racer.conf`` registers
them); ``+exp=NAME`` presets start from these.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from racer.losses.bc import check_pass_value, check_speed_weight, check_traffic_values

OFF_POLICY = ("sac", "residual_sac")
ON_POLICY = ("ppo",)
IMITATION = ("bc", "dagger", "da_rb", "dart", "smile")


@dataclass
class SACConfig:
    """``loss=sac``: TorchRL's SACLoss; automatic entropy with target -dim(A) unless ``fixed_alpha``;
    ``compile``: the gradient step through torch.compile with fused Adam (racer.training.update; numbers
    equal to float rounding, not bit for bit; the first update compiles for tens of seconds)."""

    name: str = "sac"
    lr: float = 3.0e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha_init: float = 1.0
    fixed_alpha: bool = False
    compile: bool = False


@dataclass
class ResidualSACConfig(SACConfig):
    """``loss=residual_sac``: Eq. 6 on a frozen base; anchor weight beta from ``beta_start`` to 0 over
    ``beta_steps``; ``delta`` the residual's bound per action; ``demo`` the anchor's D_demo (a distillation
    ``dataset/`` folder; None = the one next to the base)."""

    name: str = "residual_sac"
    lr: float = 1.0e-4
    alpha_init: float = 0.02
    fixed_alpha: bool = True
    alpha_n: float = 2.5
    beta_start: float = 100.0
    beta_steps: int = 400_000
    delta: tuple[float, float] = (0.15, 0.50)
    demo: Optional[str] = None


#: ImitationConfig.keep's choices.
KEEP = ("best", "last")


@dataclass
class ImitationConfig:
    """``loss=bc|dagger|da_rb|dart|smile``: distilling the teacher (see ``racer.training.imitation``).

    Attributes:
        demo_steps: teacher transitions recorded first (seed 004: 5e5).
        iterations: DAgger (DA-RB, DART, SMILe) iterations after BC (0 for bc).
        steps_per_iter: steps per iteration (seed 004: 1e5), driven by the learner (by the noisy expert for dart,
            by the mixture for smile).
        mix: the teacher acts with probability ``mix ** iteration``.
        alpha, criterion: DA-RB keeps states above ``alpha`` times the maximum of
            the criterion (``brake`` or ``all``).
        epochs, batch_size, lr, val_fraction, patience: the regression (early
            stopping on the validation share).
        corner_weight: k of Eq. 7.
        traffic_weight: k_t, the extra weight of states near other cars (stage 2; 0 = Eq. 7 alone:
            :func:`racer.losses.bc.corner_weighted_loss`).
        traffic_range: m, the nearest car's distance below which a state weighs more (with ``traffic_weight``).
        expert_noise: sigma of N(0, sigma) added to the steer whenever the expert's action is executed (DART:
            the car leaves the expert's line a little and the label stays the expert's clean action, so the
            student sees how the expert recovers); 0: the expert drives its own line.
        expert_noise_ticks: ticks each draw of that noise is held (1: a new draw every tick; 25: half a second,
            which moves the car off the line further than white noise of the same sigma); also DART's fitted
            noise's (``loss=dart``).
        triangular: peak of seed 000's triangular steering perturbations on the expert's executed steer
            (:class:`racer.training.perturb.TriangularSteer`; each peak drawn in [triangular / 2, triangular],
            either side); 0: none.
        triangular_ticks: ticks each triangular perturbation lasts (rising to its peak at the half).
        triangular_every: mean ticks between triangular perturbations (one starts with probability 1 / this on
            a tick without one).
        lead_in: m; each learner rollout's episode begins with the expert driving until the car has raced a
            distance drawn uniformly in ``[0, lead_in]`` (:class:`racer.training.lead_in.LeadIn`), so the learner
            takes over along the lap and in the pack; 0: the learner drives from the grid.
        speed_weight: a conditional student's (``model=cil_*``) speed head's share of each state's loss (seed
            001's Eq. 2: :func:`racer.losses.bc.corner_weighted_loss`); a plain student has no speed head.
        smile_alpha: ``loss=smile``: the newest student's share of SMILe's mixture (seed 000's Eq. 4, 0.2 as
            there; :func:`racer.models.smile_weights`).
        mirror: also train on every labelled state's mirror image (:mod:`racer.transforms.mirror`: the track
            reflected left to right, the steer label negated), which doubles each fit's data; needs
            ``transforms.lap_clock=false``.
        pass_weight: > 0: the student has one action head per pass decision of the expert (none, left, right)
            and a classifier of the decision whose choice drives (``racer.models.Student(branched=True)``),
            trained on the planner's decisions with this weight on their cross-entropy
            (:func:`racer.losses.bc.corner_weighted_loss`); needs ``expert=planner`` and opponents. 0: one head.
        keep: which stage's student becomes ``student.pt``: ``best`` (ranked by its closed-loop laps, or by its
            selection races with ``select_races``) or ``last`` (the final stage, trained on the whole aggregate;
            every stage is still lapped, raced and saved in ``stages/``).
    """

    name: str = "bc"
    demo_steps: int = 50_000
    iterations: int = 0
    steps_per_iter: int = 0
    mix: float = 0.5
    alpha: float = 0.5
    criterion: str = "brake"
    epochs: int = 50
    batch_size: int = 1024
    lr: float = 1.0e-3
    val_fraction: float = 0.2
    patience: int = 10
    corner_weight: float = 4.0
    traffic_weight: float = 0.0
    traffic_range: float = 20.0
    expert_noise: float = 0.0
    expert_noise_ticks: int = 1
    triangular: float = 0.0
    triangular_ticks: int = 50
    triangular_every: int = 500
    lead_in: float = 0.0
    smile_alpha: float = 0.2
    speed_weight: float = 0.05
    mirror: bool = False
    pass_weight: float = 0.0
    keep: str = "best"

    def __post_init__(self) -> None:
        if self.keep not in KEEP:
            raise ValueError(f"loss.keep={self.keep!r}: choose one of {KEEP} (the ranked best stage or the last)")
        check_traffic_values(self.traffic_weight, self.traffic_range)  # before the warm-up and practice laps
        if not 0.0 <= self.expert_noise <= 1.0:
            raise ValueError(f"loss.expert_noise={self.expert_noise}: give the sigma of the steer noise on the expert's "
                             "executed actions, 0 (off) to 1")  # fmt: skip
        if self.expert_noise_ticks < 1:
            raise ValueError(f"loss.expert_noise_ticks={self.expert_noise_ticks}: give the ticks a noise draw is held, "
                             ">= 1")  # fmt: skip
        if not 0.0 <= self.triangular <= 2.0:
            raise ValueError(f"loss.triangular={self.triangular}: give the peak steer offset of the triangular "
                             "perturbations, 0 (off) to 2")  # fmt: skip
        if self.triangular_ticks < 2 or self.triangular_every < 1:
            raise ValueError(f"loss.triangular_ticks={self.triangular_ticks}, loss.triangular_every="
                             f"{self.triangular_every}: give a perturbation's length >= 2 ticks and the mean gap "
                             "between them >= 1 tick")  # fmt: skip
        if self.lead_in < 0:
            raise ValueError(f"loss.lead_in={self.lead_in}: give the metres the expert may drive before the learner "
                             "takes over, >= 0 (0: from the grid)")  # fmt: skip
        check_pass_value(self.pass_weight)
        check_speed_weight(None, self.speed_weight)
        if not 0.0 < self.smile_alpha <= 1.0:
            raise ValueError(f"loss.smile_alpha={self.smile_alpha}: give the newest student's share of SMILe's "
                             "mixture, in (0, 1] (seed 000: 0.2)")  # fmt: skip


@dataclass
class PPOConfig:
    """``loss=ppo``: TorchRL's ClipPPOLoss with GAE; the defaults are seed 003's (from SB3's).

    Attributes:
        frames_per_batch: environment steps collected per batch, over all ``collector.envs`` TORCS instances
            (a multiple of them).
        epochs: passes over each batch; minibatch_size: transitions per gradient step.
        clip_epsilon: the ratio's clip; entropy_coeff, critic_coeff: weights of the entropy bonus and the
            value loss (squared error); max_grad_norm: the gradients' norm bound.
        gamma, lmbda: discount and GAE's lambda; normalize_advantage: per minibatch.
        stop_at_lap: end the run at the first evaluation that completes a lap (``eval_every`` > 0): the run's
            steps are then its steps to the first clean evaluation lap.
        target_kl: nats; a batch's epochs end at the first minibatch whose ``kl_approx`` (the loss's mean of the
            batch's log-prob minus the current one, before that minibatch's step) exceeds it, and that minibatch
            takes no step. None: every epoch runs (seed 003's).
    """

    name: str = "ppo"
    lr: float = 3.0e-4
    gamma: float = 0.99
    lmbda: float = 0.95
    clip_epsilon: float = 0.1
    entropy_coeff: float = 0.0
    critic_coeff: float = 0.5
    max_grad_norm: float = 0.5
    frames_per_batch: int = 1024
    epochs: int = 10
    minibatch_size: int = 128
    normalize_advantage: bool = True
    stop_at_lap: bool = False
    target_kl: Optional[float] = None


#: The loss group's options.
LOSSES = {
    "sac": SACConfig(),
    "residual_sac": ResidualSACConfig(),
    "bc": ImitationConfig(),
    "dagger": ImitationConfig(name="dagger", iterations=5, steps_per_iter=20_000),
    "da_rb": ImitationConfig(name="da_rb", iterations=5, steps_per_iter=20_000),
    "dart": ImitationConfig(name="dart", iterations=5, steps_per_iter=20_000),
    "smile": ImitationConfig(name="smile", iterations=5, steps_per_iter=20_000),
    "ppo": PPOConfig(),
}
