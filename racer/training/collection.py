"""The ``collector`` and ``replay`` nodes: how the training loops collect their steps and what they keep.

The schedules (:data:`SCHEDULES`) are run by :class:`racer.training.off_policy.OffPolicyTrainer`
(``per_step``, ``between_episodes``) and :mod:`racer.training.distributed` (``ray``); ppo's
``collector.envs`` batches TORCS instances in :class:`racer.training.on_policy.PPOTrainer`. The replay
buffer is built by :func:`racer.training.builders.make_replay_buffer`.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator, Optional

import torch

SCHEDULES = ("per_step", "between_episodes", "ray")


@dataclass
class CollectorConfig:
    """``collector``: ``per_step`` (``utd`` gradient steps after every env step), ``between_episodes``
    (``utd`` per collected step while the car is parked) or ``ray`` (sac / residual_sac: ``num_workers`` TORCS
    workers on a Ray cluster send batches of ``frames_per_batch`` steps, ``utd`` gradient steps follow each step
    received; :mod:`racer.training.distributed`). ``warmup_steps`` before learning (sac: uniform random
    actions; residual_sac: its untrained residual). ``update_threads``: torch intra-op threads of the
    gradient steps (None: the run's ``threads``; 0: every CPU this process may use). The between_episodes
    option sets 0: the car is parked while the steps run, so the core TORCS drives on is free.
    ``envs``: ppo: TORCS instances batched in one env (``TorcsEnv(num_envs=N)``, ports ``env.port`` ..
    ``env.port + N - 1``; evaluation laps run on ``env.port + N``).
    ``address``: ray: the cluster to join (``auto``: the one ``ray start`` made on this machine;
    ``HOST:PORT`` of its head; None: a local cluster started and stopped by the run). Worker k drives on port
    ``env.port + k`` (k = 1 .. num_workers) of the machine it lands on; evaluation laps run here on
    ``env.port``."""

    schedule: str = "per_step"
    warmup_steps: int = 10_000
    utd: int = 1
    update_threads: Optional[int] = None
    envs: int = 1
    num_workers: int = 2
    frames_per_batch: int = 500
    address: Optional[str] = None

    def gradient_threads(self, threads: int) -> int:
        """The intra-op thread count of the gradient steps, for a run of ``threads`` threads."""
        if self.update_threads is None:
            return threads
        return self.update_threads or len(os.sched_getaffinity(0))


@dataclass
class ReplayConfig:
    """``replay``: memmap storage of ``size`` transitions in the run folder, batches of ``batch_size``."""

    size: int = 1_000_000
    batch_size: int = 256


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block on ``n`` torch intra-op threads (:meth:`CollectorConfig.gradient_threads`), then restore
    the count it found."""
    before = torch.get_num_threads()
    if n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n != before:
            torch.set_num_threads(before)
