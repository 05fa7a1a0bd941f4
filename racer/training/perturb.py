"""Perturbations of the expert's executed action while it drives a distillation's data; the label stays the
expert's clean action, so the student sees the car off the expert's line and the expert bringing it back.

Actions are ``(2,)`` tensors in [-1, 1] (steer, accel-brake); each perturbation maps the expert's action to the
one executed, tick by tick (``tick``: the collection's step counter, every step counted, the expert's or not).

:class:`SteerNoise`       N(0, sigma) on the steer, each draw held ``hold`` ticks (``loss.expert_noise``).
:class:`FittedNoise`      DART (Laskey et al. 2017): N(0, Sigma) on both actions, Sigma the covariance of the
                          learner's errors against the expert (:func:`fit_covariance`), refitted after each
                          retraining (``loss=dart``).
:class:`TriangularSteer`  seed 000's triangular steering perturbations (as in CARLA's CIL data): now and then
                          an offset on the steer that grows linearly to a peak and falls back to 0
                          (``loss.triangular``).
"""

from __future__ import annotations

import random

import torch


class SteerNoise:
    """N(0, ``sigma``) added to the steer, a new draw on every tick that is a multiple of ``hold``; the draws
    come from Python's global ``random`` (the run's seed sets it)."""

    def __init__(self, sigma: float, hold: int = 1) -> None:
        if sigma < 0 or hold < 1:
            raise ValueError(f"steer noise sigma={sigma}, hold={hold}: give sigma >= 0 and hold >= 1 ticks")
        self.sigma, self.hold = float(sigma), int(hold)
        self.noise = 0.0

    def __call__(self, action: torch.Tensor, tick: int) -> torch.Tensor:
        if tick % self.hold == 0:
            self.noise = random.gauss(0.0, self.sigma)
        out = action.clone()
        out[..., 0] = (out[..., 0] + self.noise).clamp(-1.0, 1.0)
        return out


def fit_covariance(learner: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
    """DART's noise covariance: the mean over states of ``(learner - expert)(learner - expert)^T``, ``(A, A)``.

    ``learner`` and ``expert`` are ``(N, A)``: the learner's actions and the expert's on the same N states (the
    expert's own, noisy rollouts). DART averages each trajectory's states and then the trajectories; racer's
    collections are counted in steps, so here every state weighs the same (longer episodes weigh more).
    """
    if learner.shape != expert.shape or learner.dim() != 2 or len(learner) == 0:
        raise ValueError(f"fit_covariance: give the learner's and the expert's actions on the same states, (N, A) "
                         f"each with N >= 1 (got {tuple(learner.shape)} and {tuple(expert.shape)})")  # fmt: skip
    diff = (learner - expert).double()
    return (diff.T @ diff / len(diff)).float()


class FittedNoise:
    """N(0, ``covariance``) added to the whole action (``(A, A)``, e.g. :func:`fit_covariance`'s), a new draw
    on every tick that is a multiple of ``hold``, from its own generator seeded ``seed``; the sum is clamped to
    [-1, 1]. A zero covariance leaves the action as it is."""

    def __init__(self, covariance: torch.Tensor, hold: int = 1, seed: int = 0) -> None:
        covariance = torch.as_tensor(covariance, dtype=torch.float64)
        if covariance.dim() != 2 or covariance.shape[0] != covariance.shape[1] or not torch.isfinite(covariance).all():
            raise ValueError(f"noise covariance of shape {tuple(covariance.shape)}: give a finite square matrix, one "
                             "row per action")  # fmt: skip
        if not torch.allclose(covariance, covariance.T) or torch.linalg.eigvalsh(covariance).min() < -1e-9:
            raise ValueError(f"noise covariance {covariance.tolist()} is not symmetric positive semi-definite")
        if hold < 1:
            raise ValueError(f"noise hold={hold}: give the ticks a draw is held, >= 1")
        values, vectors = torch.linalg.eigh(covariance)
        self.covariance = covariance.float()
        self.scale = (vectors * values.clamp(min=0).sqrt()).float()  # scale @ scale.T == covariance
        self.hold = int(hold)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.noise = torch.zeros(len(covariance))

    def __call__(self, action: torch.Tensor, tick: int) -> torch.Tensor:
        if tick % self.hold == 0:
            self.noise = self.scale @ torch.randn(len(self.scale), generator=self.generator)
        return (action + self.noise.to(action.dtype)).clamp(-1.0, 1.0)


class TriangularSteer:
    """Seed 000's triangular steering perturbations: while none is under way, one starts on a tick with
    probability ``1 / every``; it lasts ``ticks`` ticks, its offset on the steer rising linearly from 0 to a
    peak at the half and back to 0; the peak's size is drawn uniformly in [``amplitude`` / 2, ``amplitude``],
    its side at random. Draws come from its own ``random.Random(seed)``; the steer is clamped to [-1, 1]."""

    def __init__(self, amplitude: float, ticks: int = 50, every: int = 500, seed: int | str = 0) -> None:
        if not 0.0 < amplitude <= 2.0 or ticks < 2 or every < 1:
            raise ValueError(f"triangular perturbation amplitude={amplitude}, ticks={ticks}, every={every}: give an "
                             "amplitude in (0, 2] of steer, ticks >= 2 and every >= 1 tick")  # fmt: skip
        self.amplitude, self.ticks, self.every = float(amplitude), int(ticks), int(every)
        self.rng = random.Random(seed)
        self.peak, self.age = 0.0, None  # age: ticks into the perturbation under way (None: none)

    def offset(self) -> float:
        """The steer offset at the perturbation's current age (0 without one)."""
        if self.age is None:
            return 0.0
        half = self.ticks / 2
        return self.peak * (1.0 - abs(self.age - half) / half)

    def __call__(self, action: torch.Tensor, tick: int) -> torch.Tensor:
        if self.age is None and self.rng.random() < 1.0 / self.every:
            size = self.rng.uniform(self.amplitude / 2, self.amplitude)
            self.peak, self.age = size if self.rng.random() < 0.5 else -size, 0
        out = action.clone()
        out[..., 0] = (out[..., 0] + self.offset()).clamp(-1.0, 1.0)
        if self.age is not None:
            self.age += 1
            if self.age > self.ticks:
                self.age = None
        return out


__all__ = ["FittedNoise", "SteerNoise", "TriangularSteer", "fit_covariance"]
