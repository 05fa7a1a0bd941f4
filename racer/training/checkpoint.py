"""The files a SAC or residual SAC run keeps in its folder, written atomically and read back verified.

``checkpoint/`` (:data:`CHECKPOINT`), replaced as a whole by :func:`save_checkpoint`:

- ``state.pt`` (:data:`STATE`), a ``torch.save`` dict read with ``weights_only=True``:
  ``"loss"`` (the loss module's state dict: actor, critics, target critics,
  log alpha), ``"optimisers"`` (``{name: state dict}``, the names of
  :func:`racer.training.builders.make_optimisers`), ``"counters"``
  (``env_steps``, ``updates``, ``episodes``), ``"best_lap"`` (s, the fastest
  evaluation lap so far, or None), ``"rng"`` (torch, numpy and Python random
  states, see :func:`_rng_state`) and ``"time"`` (Unix time of writing);
- ``replay/`` (:data:`REPLAY`): the replay buffer's ``dumps``, exactly the
  transitions the counters count.

``best_policy.pt`` (:data:`BEST_POLICY`), replaced by :func:`save_best_policy`
at each evaluation lap faster than the earlier ones: ``"actor"`` (the actor's
parameters, keys flattened with ``"."``), ``"lap_time"`` (s) and
``"env_steps"``.

A missing file raises :class:`FileNotFoundError`, an unreadable or incomplete
one :class:`ValueError`; both name the folder and what to give instead.
"""

from __future__ import annotations

import pickle
import random
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import ReplayBuffer

from racer.atomic import atomic_dir, atomic_path

CHECKPOINT = "checkpoint"
STATE = "state.pt"
REPLAY = "replay"
BEST_POLICY = "best_policy.pt"  # the actor of the fastest evaluation lap: {"actor", "lap_time", "env_steps"}
STATE_KEYS = ("loss", "optimisers", "counters", "rng")
HINT = ("give the folder of a racer.train sac or residual_sac run that wrote a checkpoint (it writes checkpoint/ "
        "every checkpoint_every steps and at the end)")  # fmt: skip


# -- checkpoint/ ----------------------------------------------------------------


def save_checkpoint(
    run_dir: Path,
    loss: nn.Module,
    optimisers: dict[str, torch.optim.Optimizer],
    counters: dict[str, int],
    buffer: ReplayBuffer,
    best_lap: float | None = None,
) -> Path:
    """Write ``run_dir/checkpoint/`` atomically (a complete new folder renamed over the old one); returns it."""
    final = Path(run_dir) / CHECKPOINT
    with atomic_dir(final) as tmp:
        torch.save(
            {
                "loss": loss.state_dict(),
                "optimisers": {k: o.state_dict() for k, o in optimisers.items()},
                "counters": dict(counters),
                "best_lap": best_lap,
                "rng": _rng_state(),
                "time": time.time(),
            },
            tmp / STATE,
        )
        buffer.dumps(tmp / REPLAY)
    return final


def read_state(run_dir: Path) -> dict:
    """``run_dir/checkpoint/state.pt``, checked to hold every key of the format."""
    path = Path(run_dir) / CHECKPOINT / STATE
    if not path.is_file():
        raise FileNotFoundError(f"{path.parent} holds no checkpoint ({STATE}): was the run started? {HINT}")
    state = _load(path)
    missing = [k for k in STATE_KEYS if k not in state] if isinstance(state, dict) else list(STATE_KEYS)
    if missing:
        raise ValueError(f"{path} is not a racer.train checkpoint (no {', '.join(missing)}); {HINT}")
    return state


def load_networks(run_dir: Path, loss: nn.Module) -> dict:
    """Load the checkpoint's networks into ``loss`` (nothing else); returns the state."""
    state = read_state(run_dir)
    loss.load_state_dict(state["loss"])
    return state


def load_checkpoint(
    run_dir: Path, loss: nn.Module, optimisers: dict[str, torch.optim.Optimizer], counters: dict[str, int]
) -> dict:
    """Load the checkpoint's networks, optimisers, counters (updated in place) and random states; returns the state.

    The replay buffer is separate (:func:`load_replay`): the caller builds an empty one first.
    """
    state = load_networks(run_dir, loss)
    for k, o in optimisers.items():
        if k not in state["optimisers"]:
            raise ValueError(f"{Path(run_dir) / CHECKPOINT / STATE} has no {k!r} optimiser (it holds "
                             f"{sorted(state['optimisers'])}): resume with the run's own loss settings")  # fmt: skip
        o.load_state_dict(state["optimisers"][k])
    counters.update(state["counters"])
    _set_rng_state(state["rng"])
    return state


def load_replay(run_dir: Path, buffer: ReplayBuffer) -> ReplayBuffer:
    """Fill ``buffer`` (empty, built like the run's) from ``run_dir/checkpoint/replay``; returns it."""
    folder = Path(run_dir) / CHECKPOINT / REPLAY
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder.parent} holds no replay buffer ({REPLAY}/); {HINT}")
    buffer.loads(folder)
    return buffer


# -- best_policy.pt ---------------------------------------------------------------


def save_best_policy(run_dir: Path, loss: nn.Module, lap_time: float, env_steps: int) -> Path:
    """Write the actor's parameters of ``loss`` to ``run_dir/best_policy.pt`` atomically; returns the path."""
    path = Path(run_dir) / BEST_POLICY
    actor = loss.actor_network_params.data.flatten_keys(".").to_dict()
    with atomic_path(path) as tmp:
        torch.save({"actor": actor, "lap_time": lap_time, "env_steps": env_steps}, tmp)
    return path


def load_best_policy(run_dir: Path) -> TensorDictBase:
    """The actor's parameters saved in ``run_dir/best_policy.pt`` (nested keys, ready for ``to_module``)."""
    path = Path(run_dir) / BEST_POLICY
    if not path.is_file():
        raise FileNotFoundError(f"{Path(run_dir)} holds no {BEST_POLICY}: none of the run's evaluations completed "
                                "a lap (or it is not a racer.train sac or residual_sac run); use run_weights=last, "
                                "or a run whose evaluations lapped")  # fmt: skip
    hint = "use run_weights=last, or a run whose evaluations lapped"
    saved = _load(path, hint)
    if not isinstance(saved, dict) or "actor" not in saved:
        raise ValueError(f"{path} holds no actor parameters; {hint}")
    return TensorDict(saved["actor"], batch_size=[]).unflatten_keys(".")


def _load(path: Path, hint: str = HINT):
    """``torch.load(path, weights_only=True)``; a damaged or foreign file raises ValueError naming it and ``hint``."""
    try:
        return torch.load(path, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError) as e:
        raise ValueError(f"{path} is unreadable by torch.load(weights_only=True) ({type(e).__name__}): it was not "
                         f"written by racer.train, or it was damaged; {hint}") from e  # fmt: skip


# -- random states ------------------------------------------------------------------


def _rng_state() -> dict:
    """torch, numpy and Python random states, in types ``torch.load(weights_only=True)`` accepts."""
    _, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
                  "cached": float(cached)},  # fmt: skip
        "python": random.getstate(),
    }


def _set_rng_state(state: dict) -> None:
    """Restore the random states :func:`_rng_state` returned."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
