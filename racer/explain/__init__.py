"""Attributions: which of its inputs a policy's action depends on, per input and per frame (seed 003's idea).

    f = action_function(policy)                    # (n, obs_dim) -> (n, act_dim), differentiable
    attr = attribute(f, observations, component=0, method="integrated_gradients")   # (n, obs_dim)
    w = beam_weights(attr)                         # (n, 19): |attribution| over the range finders, summing to 1
    dev = weighted_deviance(w, reference_angles(track))    # (n,) degrees

Seed 003 explains a camera policy with Grad-CAM; racer's policies read
Table 1's sensor vector, so the analogue is one attribution per input, from
Captum: ``integrated_gradients`` (the path integral of the gradient from a
baseline, zeros by default, to the input: the attributions sum to f(x) -
f(baseline)) or ``saliency`` (the gradient itself, signed).

*Weighted beam deviance* transposes seed 003's weighted spatial deviance
to the 19 range finders: the attributions of the beams, in absolute value
and normalised to weights ``w_i`` over the beam angles ``theta_i`` (deg), and
``delta_w = sum_i w_i |theta_i - theta_ref|``, the mean angular distance of the
policy's attention from a reference direction. The reference here is the
longest beam's angle: the direction in which the track stays open furthest,
where a driver looks to place the car through a bend (on a straight, 0; into a
bend, toward its exit past the inside edge). Low values: attention on the
road ahead; high: spread over the sides. Frames whose beams get no attribution
give NaN.

``python -m racer.explain`` (:mod:`racer.explain.__main__`) records a lap of a
trained policy and writes the attributions, deviances and plots
(:mod:`racer.explain.plots`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from racer.protocol import DEFAULT_ANGLES
from racer.keys import ACTION, OBSERVATION
from racer.transforms.observation import BEAMS

__all__ = ["METHODS", "action_function", "attribute", "beam_weights", "component_of", "reference_angles", "weighted_deviance"]

METHODS = ("integrated_gradients", "saliency")
ANGLES = np.asarray(DEFAULT_ANGLES, dtype=np.float64)  # deg, negative to the left (SCR convention)


def action_function(policy) -> Callable[[torch.Tensor], torch.Tensor]:
    """The differentiable map ``observation (n, obs_dim) -> action (n, act_dim)`` behind a racer policy.

    Accepts a :class:`racer.models.StudentPolicy` (its student), a
    :class:`racer.training.run_policy.RunPolicy` (the run's actor, deterministic, after a PPO run's observation
    normalisation), a TensorDict module writing ``"action"`` from ``"observation"``, or a plain ``nn.Module``
    on tensors.
    """
    from racer.models import StudentPolicy

    if isinstance(policy, StudentPolicy):
        return policy.model
    norm = None
    if hasattr(policy, "actor") and hasattr(policy, "settings"):  # a RunPolicy
        norm = getattr(policy.policy, "obs_norm", None)
        policy = policy.actor
    module = policy
    if isinstance(module, torch.nn.Module) and not hasattr(module, "in_keys"):
        return module

    def f(obs: torch.Tensor) -> torch.Tensor:
        x = obs if norm is None else (obs - norm["loc"]) / norm["scale"]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return module(TensorDict({OBSERVATION: x}, batch_size=obs.shape[:1]))[ACTION]

    return f


def attribute(f: Callable[[torch.Tensor], torch.Tensor], observations: torch.Tensor, component: int = 0,
              method: str = "integrated_gradients", baseline: torch.Tensor | None = None, n_steps: int = 32,
              batch_size: int = 256) -> torch.Tensor:  # fmt: skip
    """Attributions ``(n, obs_dim)`` of action ``component`` to each input, by ``method`` (:data:`METHODS`);
    ``baseline`` (integrated gradients; default zeros) is ``(obs_dim,)`` or ``(n, obs_dim)``."""
    from captum.attr import IntegratedGradients, Saliency

    if method not in METHODS:
        raise ValueError(f"method={method!r}: choose one of {METHODS}")
    obs = observations.detach().to(torch.float32)
    if obs.ndim != 2:
        raise ValueError(f"observations must be (frames, obs_dim); got shape {tuple(obs.shape)}")
    forward = component_of(f, component)

    out = []
    for chunk in obs.split(batch_size):
        chunk = chunk.clone().requires_grad_(True)
        with torch.enable_grad():
            if method == "saliency":
                out.append(Saliency(forward).attribute(chunk, abs=False).detach())
            else:
                base = torch.zeros_like(chunk) if baseline is None else baseline.expand_as(chunk).to(chunk.dtype)
                out.append(IntegratedGradients(forward).attribute(chunk, baselines=base, n_steps=n_steps).detach())
    return torch.cat(out)


def component_of(f: Callable[..., torch.Tensor], component: int) -> Callable[..., torch.Tensor]:
    """``(x, *args) -> f(x, *args)[:, component]``, with a ValueError naming a component the action does not
    have."""

    def forward(x: torch.Tensor, *args) -> torch.Tensor:
        out = f(x, *args)
        if not 0 <= component < out.shape[-1]:
            raise ValueError(f"component={component}: the policy's action has {out.shape[-1]} values")
        return out[:, component]

    return forward


def beam_weights(attributions: torch.Tensor | np.ndarray) -> np.ndarray:
    """``(n, 19)``: the range finders' absolute attributions, each frame's normalised to sum 1 (NaN where all
    are 0)."""
    a = np.abs(np.asarray(attributions, dtype=np.float64)[:, BEAMS])
    total = a.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, a / total, np.nan)


def reference_angles(track: np.ndarray) -> np.ndarray:
    """``(n,)`` deg: each frame's longest beam's angle (the raw ``track`` readings, ``(n, 19)`` m; ties: the
    beam nearest straight ahead)."""
    r = np.asarray(track, dtype=np.float64)
    longest = r.max(axis=1, keepdims=True)
    at = np.where(np.isclose(r, longest), np.abs(ANGLES)[None, :], np.inf).argmin(axis=1)
    return ANGLES[at]


def weighted_deviance(weights: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``(n,)`` deg: ``sum_i w_i |theta_i - theta_ref|`` per frame (``weights`` from :func:`beam_weights`)."""
    return np.sum(np.asarray(weights) * np.abs(ANGLES[None, :] - np.asarray(reference)[:, None]), axis=1)
