"""Collection on a Ray cluster (``collector=ray``): TORCS workers for the off-policy loop.

``collector.num_workers`` workers, each a TorchRL :class:`~torchrl.collectors.distributed.RayCollector`
worker (an actor asking for one CPU) that builds its own env with :func:`worker_env`: a TORCS instance on
port ``env.port + k`` (k = 1 .. num_workers) of the machine it runs on, under the run's transform stack in
training mode. Each sends batches of ``collector.frames_per_batch`` transitions as it fills them (first
ready, first served); :class:`ActorWeights` sends the learner's actor to every worker after each batch. The
first ``collector.warmup_steps`` of a sac run are uniform random actions, spread over the workers.

A worker needs racer, TORCS and racer's robot installed (``scripts/setup.sh``) on its machine. On one
machine the run starts its own local cluster and stops it at the end; for several, start a head
(``ray start --head --port 6379``), join each other machine to it (``ray start --address HEAD:6379``) and
give ``collector.address=HEAD:6379`` (``auto``: a cluster this machine has joined).
"""

from __future__ import annotations

import copy
import os
import warnings
from collections.abc import Iterator
from dataclasses import replace
from functools import partial

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType

from racer.task import make_env

RAY_HINT = "collector=ray needs Ray: pip install 'ray>=2.40' (in racer's dev extras: pip install -e '.[dev]')"
WORKER_MEMORY = 2 * 1024**3  # bytes a worker reserves on its node (its TORCS and env)


def worker_env(env_config, transforms, track_cache, port: int, seed: int = 0) -> TransformedEnv:
    """A worker's env: ``env_config`` on ``port`` under the stack of ``transforms``, in training mode, its
    ``random_grid`` draws seeded by ``seed``."""
    env = make_env(replace(env_config, port=port), transforms, track_cache)
    env.set_seed(seed)
    env.transform.train()
    return env


class ActorWeights:
    """The learner's actor as the CPU weights a worker loads (the learner may be on a GPU)."""

    def __init__(self, actor: torch.nn.Module) -> None:
        self.actor = actor

    def worker_copy(self) -> torch.nn.Module:
        """A CPU copy of the actor, the policy the workers are built with."""
        return copy.deepcopy(self.actor).to("cpu")

    def __call__(self) -> TensorDictBase:
        return TensorDict.from_module(self.actor).data.to("cpu")


def ray_transitions(settings, actor: torch.nn.Module, steps: int, random_steps: int) -> Iterator[TensorDictBase]:
    """Transitions from ``settings.collector.num_workers`` Ray workers, one at a time, until ``steps`` were
    collected or the caller stops; the first ``random_steps`` (over all workers) are uniform random actions.
    The workers close their TORCS and the cluster the run started stops when the iterator ends."""
    try:
        import ray
        from torchrl.collectors.distributed import RayCollector
    except ImportError as e:
        raise ImportError(f"{RAY_HINT} ({e})") from None
    c = settings.collector
    started = not ray.is_initialized()
    if started:
        local = {"num_cpus": max(os.cpu_count() or 1, c.num_workers), "include_dashboard": False}
        ray.init(address=c.address, **({} if c.address else local), log_to_driver=False)
    weights = ActorWeights(actor)
    makers = [partial(worker_env, settings.env, settings.transforms, settings.track_cache, settings.env.port + k,
                      settings.seed + k) for k in range(1, c.num_workers + 1)]  # fmt: skip
    with warnings.catch_warnings():  # random warm-up frames of async workers: racer's loop does not rely on their order
        warnings.filterwarnings("ignore", message="async distributed data collection with init_random_frames")
        collector = RayCollector(
            makers, weights.worker_copy(), frames_per_batch=c.frames_per_batch, total_frames=steps,
            init_random_frames=random_steps, exploration_type=ExplorationType.RANDOM, sync=False,
            num_collectors=c.num_workers, device="cpu",
            remote_configs={"num_cpus": 1, "num_gpus": 0, "memory": WORKER_MEMORY},
        )  # fmt: skip
    try:
        collector.update_policy_weights_(weights())
        for batch in collector:
            yield from batch.reshape(-1).unbind(0)
            collector.update_policy_weights_(weights())
    finally:
        ray.get([worker.shutdown.remote() for worker in collector.remote_collectors])  # each closes its TORCS
        collector.shutdown()
        if started:
            ray.shutdown()


__all__ = ["ActorWeights", "RAY_HINT", "ray_transitions", "worker_env"]
