"""A policy on the learner's device, acting on the env's CPU TensorDicts.

    policy = OnDevice(actor, "cuda")      # actor's parameters on the GPU
    td = env.step(policy(td))             # td stays on the CPU

Each call sends the actor's ``in_keys`` (the observation: 32 floats a car) to
the device and brings its ``out_keys`` (action, and the distribution's
parameters) back. On the CPU the moves are no-ops: the trainers act through
it on every device, so one code path serves both. :func:`learner_device` checks
the run's ``device=`` setting against what this machine has.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["OnDevice", "learner_device"]


class OnDevice:
    """``td -> td``: ``module`` (on ``device``) applied to ``td`` (on the CPU); its outputs are written into ``td``.

    Args:
        module: a TensorDict module with ``in_keys`` and ``out_keys`` (e.g. the SAC actor).
        device: where ``module``'s parameters are.
    """

    def __init__(self, module: TensorDictModuleBase, device: torch.device | str) -> None:
        self.module = module
        self.device = torch.device(device)
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        out = self.module(td.select(*self.in_keys).to(self.device))
        return td.update(out.select(*self.out_keys, strict=False).to(td.device or "cpu"))


def learner_device(device: str) -> str:
    """``device`` checked: a torch device of type cpu or cuda that this machine has."""
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device={device!r} is not a torch device; use cpu, cuda or cuda:N") from None
    if parsed.type not in ("cpu", "cuda"):
        raise ValueError(f"device={device!r}: the learner runs on cpu or cuda")
    if parsed.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(
                f"device={device!r}: torch {torch.__version__} sees no CUDA device (torch.cuda.is_available() is "
                "False); use device=cpu, or a CUDA build of torch on a machine with a GPU"
            )
        if parsed.index is not None and parsed.index >= torch.cuda.device_count():
            raise ValueError(f"device={device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return str(parsed)
