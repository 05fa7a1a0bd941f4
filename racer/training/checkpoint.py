"""The files a SAC, residual SAC or PPO run keeps in its folder, written atomically and read back verified.

``checkpoint/`` (:data:`CHECKPOINT`), written as a whole by :func:`save_checkpoint`
through :func:`racer.atomic.atomic_dir`: a symlink to the current complete
version, ``.checkpoint.versions/N/``; the version before it is kept (until the
next checkpoint succeeds) as a fallback. Each version holds:

- ``state.pt`` (:data:`STATE`), a ``torch.save`` dict read with ``weights_only=True``:
  ``"loss"`` (the loss module's state dict: actor, critics, target critics,
  log alpha), ``"optimisers"`` (``{name: state dict}``, the names of
  :func:`racer.training.builders.make_optimisers`), ``"counters"``
  (``env_steps``, ``updates``, ``episodes``), ``"best_lap"`` (s, the fastest
  evaluation lap so far, or None), ``"rng"`` (torch, numpy and Python random
  states, see :func:`rng_state`), ``"time"`` (Unix time of writing) and ``"config"`` (the run's
  ``config.yaml`` then, or None: a resume refuses a config.yaml changed since, but for
  :data:`RESUME_OVERRIDES`);
- ``replay/`` (:data:`REPLAY`): the replay buffer's ``dumps``, exactly the
  transitions the counters count;
- ``MANIFEST.json`` (:data:`racer.atomic.MANIFEST`), written last: the size and
  sha256 of every file above.

Reading verifies the manifest first (:func:`load_checkpoint` and
:func:`load_replay` the whole folder, :func:`load_networks` only ``state.pt``).
When the current version is damaged, the newest earlier complete one is used
instead, with a warning on stderr naming the damaged file; when there is none,
ValueError names the damaged file. A folder from before manifests (a real
``checkpoint/`` folder) is read unverified, with a warning; a version in
``.checkpoint.versions/`` without a manifest is damaged.

``best_policy.pt`` (:data:`BEST_POLICY`), replaced by :func:`save_best_policy`
at each evaluation lap faster than the earlier ones: ``"actor"`` (the actor's
parameters, keys flattened with ``"."``), ``"lap_time"`` (s) and
``"env_steps"``; with selection races, at each better selection result,
with ``"selection"`` (its totals) and ``"lap_time"`` None without a lap; a
ppo run's also ``"obs_norm"`` (its observation statistics then, or None).

A ppo run's ``state.pt`` has no ``replay/`` beside it and adds ``"transforms"``
(the transform stack's state dict: VecNorm's running statistics),
``"obs_norm"`` and ``"first_lap_steps"``.

A missing file raises :class:`FileNotFoundError`, an unreadable, damaged or
incomplete one :class:`ValueError`; both name the file and what to give instead.
"""

from __future__ import annotations

import os
import random
import sys
import time
import warnings
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import ReplayBuffer

from racer.atomic import MANIFEST, atomic_dir, atomic_path, in_store, verify_dir, versions

CHECKPOINT = "checkpoint"
STATE = "state.pt"
REPLAY = "replay"
BEST_POLICY = "best_policy.pt"  # the actor of the fastest evaluation lap: {"actor", "lap_time", "env_steps"}
STATE_KEYS = ("loss", "optimisers", "counters", "rng")
CONFIG = "config.yaml"  # the run's resolved settings, in its folder (racer.train writes it)
#: The settings a resumed run may change (its length, where and with how many threads it runs, its logging):
#: every other setting of the run's config.yaml must be the one its checkpoint was made with.
RESUME_OVERRIDES = ("resume", "total_steps", "loss.iterations", "env.port", "threads", "device", "collector.update_threads",
                    "collector.num_workers", "collector.address", "logger.")  # fmt: skip
HINT = ("give the folder of a racer.train sac, residual_sac or ppo run that wrote a checkpoint (it writes checkpoint/ "
        "every checkpoint_every steps and at the end)")  # fmt: skip


# -- checkpoint/ ----------------------------------------------------------------


def save_checkpoint(
    run_dir: Path,
    loss: nn.Module,
    optimisers: dict[str, torch.optim.Optimizer],
    counters: dict[str, int],
    buffer: ReplayBuffer | None,
    best_lap: float | None = None,
    extra: dict | None = None,
) -> Path:
    """Write a new version of ``run_dir/checkpoint/`` (:func:`racer.atomic.atomic_dir`: manifest, fsync, one
    rename; the version it replaces is kept); returns ``run_dir/checkpoint``. ``buffer`` None (an on-policy
    run) writes no ``replay/``; ``extra`` entries (tensors, numbers, dicts of them) join ``state.pt``."""
    final = Path(run_dir) / CHECKPOINT
    with atomic_dir(final) as tmp:
        torch.save(
            {
                "loss": loss.state_dict(),
                "optimisers": {k: o.state_dict() for k, o in optimisers.items()},
                "counters": dict(counters),
                "best_lap": best_lap,
                "rng": rng_state(),
                "time": time.time(),
                "config": _read_config(run_dir),
                **(extra or {}),
            },
            tmp / STATE,
        )
        if buffer is not None:
            buffer.dumps(tmp / REPLAY)
    return final


def checkpoint_folder(run_dir: Path, only: Iterable[str] | None = None) -> Path:
    """The newest version of ``run_dir/checkpoint`` that its manifest verifies (every file, or the relative
    paths ``only``): the current one, else the newest earlier one, with a warning on stderr naming the damage.

    Raises:
        FileNotFoundError: the run has no checkpoint.
        ValueError: every version is damaged (the message names the current one's damaged file).
    """
    path = Path(run_dir) / CHECKPOINT
    candidates = versions(path)
    if not candidates or not any((c / STATE).exists() or (c / MANIFEST).exists() for c in candidates):
        raise FileNotFoundError(f"{path} holds no checkpoint ({STATE}): was the run started? {HINT}")
    only = None if only is None else tuple(only)
    damage: list[str] = []
    if path.is_symlink() and not path.exists():
        damage.append(f"{path} links to {os.readlink(path)}, which is missing")
    for folder in candidates:
        problem, fresh = _verify(folder, only)
        if problem is None:
            if damage and fresh:
                print(f"warning: {damage[0]}; using the previous checkpoint {folder} instead", file=sys.stderr)
            return folder
        damage.append(problem)
    kept = len(candidates) - path.is_dir()
    earlier = f" (and the {kept} earlier one{'s' * (kept > 1)} kept beside it too)" if kept else ""
    raise ValueError(f"{damage[0]}{earlier}: the checkpoint of {run_dir} is damaged and there is no good earlier "
                     "one to fall back to; start a new run (without resume=), or resume from a copy of the run "
                     "made before the damage")  # fmt: skip


def read_state(run_dir: Path, only_state: bool = False) -> dict:
    """``state.pt`` of the newest verified checkpoint (:func:`checkpoint_folder`: the whole folder verified, or
    only ``state.pt`` when ``only_state``), checked to hold every key of the format."""
    folder = checkpoint_folder(run_dir, (STATE,) if only_state else None)
    path = folder / STATE
    if not path.is_file():
        raise FileNotFoundError(f"{folder} holds no checkpoint ({STATE}): was the run started? {HINT}")
    state = load_file(path)
    missing = [k for k in STATE_KEYS if k not in state] if isinstance(state, dict) else list(STATE_KEYS)
    if missing:
        raise ValueError(f"{path} is not a racer.train checkpoint (no {', '.join(missing)}); {HINT}")
    return state


def load_networks(run_dir: Path, loss: nn.Module) -> dict:
    """Load the checkpoint's networks into ``loss`` (nothing else; only ``state.pt`` verified); returns the state."""
    state = read_state(run_dir, only_state=True)
    loss.load_state_dict(state["loss"])
    return state


def load_checkpoint(
    run_dir: Path, loss: nn.Module, optimisers: dict[str, torch.optim.Optimizer], counters: dict[str, int]
) -> dict:
    """Load the checkpoint's networks, optimisers, counters (updated in place) and random states; returns the state.

    The whole checkpoint (replay buffer included) is verified first, so :func:`load_replay` reads the same
    version. The replay buffer is separate (:func:`load_replay`): the caller builds an empty one first.
    """
    state = read_state(run_dir)
    _check_settings(run_dir, state.get("config"))
    loss.load_state_dict(state["loss"])
    for k, o in optimisers.items():
        if k not in state["optimisers"]:
            raise ValueError(f"{Path(run_dir) / CHECKPOINT / STATE} has no {k!r} optimiser (it holds "
                             f"{sorted(state['optimisers'])}): resume with the run's own loss settings")  # fmt: skip
        o.load_state_dict(state["optimisers"][k])
    counters.update(state["counters"])
    set_rng_state(state["rng"])
    return state


def _read_config(run_dir: Path) -> str | None:
    path = Path(run_dir) / CONFIG
    return path.read_text() if path.is_file() else None


def _check_settings(run_dir: Path, saved: str | None) -> None:
    """Raise ValueError naming each setting of ``run_dir/config.yaml`` (but :data:`RESUME_OVERRIDES`) that differs
    from ``saved``, the config.yaml its checkpoint was made with (None: a checkpoint from before they kept it)."""
    current = _read_config(run_dir)
    if saved is None or current is None:
        return
    then, now = _flat_settings(saved), _flat_settings(current)
    changed = [f"{k}={now.get(k, '(unset)')} (the checkpoint's: {then.get(k, '(unset)')})"
               for k in sorted(set(then) | set(now)) if not k.startswith(RESUME_OVERRIDES) and then.get(k) != now.get(k)]  # fmt: skip
    if changed:
        raise ValueError(
            f"{Path(run_dir) / CONFIG} differs from the settings its checkpoint was made with: {'; '.join(changed)}. "
            "A resumed run keeps its settings: put the checkpoint's values back, or start a new run (without "
            "resume=) with the new ones"
        )


def _flat_settings(text: str) -> dict[str, object]:
    """A config.yaml's settings as dotted key -> value."""
    from omegaconf import OmegaConf

    def flat(node, prefix: str) -> dict[str, object]:
        if not isinstance(node, dict):
            return {prefix[:-1]: node}
        return {k: v for key, child in node.items() for k, v in flat(child, f"{prefix}{key}.").items()}

    return flat(OmegaConf.to_container(OmegaConf.create(text)), "")


def load_replay(run_dir: Path, buffer: ReplayBuffer) -> ReplayBuffer:
    """Fill ``buffer`` (empty, built like the run's) from the verified checkpoint's ``replay/``; returns it."""
    checkpoint = checkpoint_folder(run_dir)
    folder = checkpoint / REPLAY
    if not folder.is_dir():
        raise FileNotFoundError(f"{checkpoint} holds no replay buffer ({REPLAY}/); {HINT}")
    buffer.loads(folder)
    return buffer


#: Verifications done in this process: (folder's real path, legacy, manifest's inode, mtime and size, the files
#: checked or None for all) -> the problem or None; so load_checkpoint then load_replay hash a large buffer once.
_VERIFIED: dict[tuple, str | None] = {}


def _verify(folder: Path, only: tuple[str, ...] | None) -> tuple[str | None, bool]:
    """``(problem, fresh)``: what is wrong with ``folder`` (None: nothing; a real folder at ``checkpoint/`` without a
    manifest, from before manifests, passes with a warning; a kept version without one is damaged) and whether
    this call found it out (False: remembered)."""
    manifest = folder / MANIFEST
    legacy = not manifest.exists()
    if legacy and not (folder / STATE).is_file():
        return f"{folder} holds neither {STATE} nor {MANIFEST}", True
    if legacy and in_store(folder):
        return f"{folder} has no {MANIFEST}, which every kept version has: it is incomplete or damaged", True
    st = (folder / STATE if legacy else manifest).stat()
    key = (os.path.realpath(folder), legacy, st.st_ino, st.st_mtime_ns, st.st_size)
    if _VERIFIED.get((*key, None), "") is None:  # the whole folder verified earlier
        return None, False
    if (*key, only) in _VERIFIED:
        return _VERIFIED[(*key, only)], False
    if legacy:
        print(f"warning: {folder} has no {MANIFEST} (written before checkpoints carried one): reading it "
              "unverified", file=sys.stderr)  # fmt: skip
        _VERIFIED[(*key, None)] = None
        return None, True
    try:
        verify_dir(folder, only)
        problem = None
    except (ValueError, FileNotFoundError) as e:
        problem = str(e)
    _VERIFIED[(*key, only)] = problem
    return problem, True


# -- best_policy.pt ---------------------------------------------------------------


def save_best_policy(run_dir: Path, loss: nn.Module, lap_time: float | None, env_steps: int,
                     extra: dict | None = None) -> Path:  # fmt: skip
    """Write the actor's parameters of ``loss`` to ``run_dir/best_policy.pt`` atomically (``extra`` entries
    beside them: ppo's observation statistics); returns the path."""
    path = Path(run_dir) / BEST_POLICY
    actor = loss.actor_network_params.data.cpu().flatten_keys(".").to_dict()
    with atomic_path(path) as tmp:
        torch.save({"actor": actor, "lap_time": lap_time, "env_steps": env_steps, **(extra or {})}, tmp)
    return path


def load_best_policy(run_dir: Path, with_extra: bool = False):
    """The actor's parameters saved in ``run_dir/best_policy.pt`` (nested keys, ready for ``to_module``); with
    ``with_extra``, (parameters, the file's other entries)."""
    path = Path(run_dir) / BEST_POLICY
    if not path.is_file():
        raise FileNotFoundError(f"{Path(run_dir)} holds no {BEST_POLICY}: none of the run's evaluations completed "
                                "a lap (or it is not a racer.train sac, residual_sac or ppo run); use run_weights=last, "
                                "or a run whose evaluations lapped")  # fmt: skip
    hint = "use run_weights=last, or a run whose evaluations lapped"
    saved = load_file(path, hint)
    if not isinstance(saved, dict) or "actor" not in saved:
        raise ValueError(f"{path} holds no actor parameters; {hint}")
    params = TensorDict(saved["actor"], batch_size=[]).unflatten_keys(".")
    return (params, {k: v for k, v in saved.items() if k != "actor"}) if with_extra else params


def load_file(path: Path, hint: str = HINT):
    """``torch.load(path, map_location="cpu", weights_only=True)`` (a GPU run's files load anywhere); a damaged or foreign file raises ValueError naming it and ``hint``
    (never torch's own advice, which suggests the unsafe ``weights_only=False``)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            loaded = torch.load(path, map_location="cpu", weights_only=True)
        except (PermissionError, IsADirectoryError):
            raise
        except Exception as e:  # noqa: BLE001  (RuntimeError, UnpicklingError, EOFError, KeyError, OSError ...)
            raise ValueError(f"{path} is damaged or not a racer checkpoint (torch.load(weights_only=True) failed: "
                             f"{type(e).__name__}); {hint}") from None  # fmt: skip
    for w in caught:  # a good file's warnings, as torch.load would have shown them
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return loaded


# -- random states ------------------------------------------------------------------


def rng_state() -> dict:
    """torch (CPU, and each CUDA device once CUDA is in use), numpy and Python random states, in types
    ``torch.load(weights_only=True)`` accepts."""
    _, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else [],
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss),
                  "cached": float(cached)},  # fmt: skip
        "python": random.getstate(),
    }


def set_rng_state(state: dict) -> None:
    """Restore the random states :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    if state.get("cuda"):
        torch.cuda.set_rng_state_all(state["cuda"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
