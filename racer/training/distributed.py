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
from datetime import timedelta
from functools import partial

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType

from racer.task import make_env

RAY_HINT = "collector=ray needs Ray: pip install 'ray>=2.40' (in racer's dev extras: pip install -e '.[dev]')"
WORKER_MEMORY = 2 * 1024**3  # bytes a worker reserves on its node (its TORCS and env)
#: How long the learner and its workers wait for each other while TorchRL's weight sync connects them (a Gloo
#: process group). TorchRL fixes 60 s (``torchrl.weight_update._ray._DIST_TIMEOUT``), which workers starting
#: torch and TORCS on a loaded 2-core machine miss ("Gloo connectFullMesh failed ... timed out connecting").
WEIGHT_SYNC_TIMEOUT = timedelta(minutes=10)


def allow_slow_workers() -> None:
    """Give TorchRL's Ray weight sync :data:`WEIGHT_SYNC_TIMEOUT` to connect, in this process: the learner calls
    it, and every worker runs it first (Ray's ``worker_process_setup_hook``). RuntimeError when the installed
    TorchRL no longer has the setting (racer pins the version it was tested with)."""
    from torchrl.weight_update import _ray

    if not isinstance(getattr(_ray, "_DIST_TIMEOUT", None), timedelta):
        raise RuntimeError("this TorchRL has no torchrl.weight_update._ray._DIST_TIMEOUT: racer's collector=ray "
                           "cannot lengthen its weight-sync timeout; install the torchrl version pyproject.toml pins")
    _ray._DIST_TIMEOUT = WEIGHT_SYNC_TIMEOUT


#: The run's Ray runtime environment: :func:`allow_slow_workers` runs in each worker before any of its code.
WORKER_RUNTIME_ENV = {"worker_process_setup_hook": f"{__name__}.allow_slow_workers"}


def join_cluster(collector) -> bool:
    """Connect to the cluster of ``collector`` (a :class:`racer.training.collection.CollectorConfig`:
    ``address``, or a local cluster of this machine's CPUs), its workers under :data:`WORKER_RUNTIME_ENV`.
    True when this call connected (the caller shuts Ray down); False when Ray was already initialised (the
    workers then wait TorchRL's own 60 s for the weight sync)."""
    import ray

    if ray.is_initialized():
        return False
    local = {"num_cpus": max(os.cpu_count() or 1, collector.num_workers), "include_dashboard": False}
    ray.init(address=collector.address, **({} if collector.address else local), log_to_driver=False,
             runtime_env=WORKER_RUNTIME_ENV)  # fmt: skip
    return True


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
    started = join_cluster(c)
    allow_slow_workers()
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


__all__ = [
    "ActorWeights", "RAY_HINT", "WEIGHT_SYNC_TIMEOUT", "WORKER_RUNTIME_ENV", "allow_slow_workers", "join_cluster",
    "ray_transitions", "worker_env",
]  # fmt: skip
