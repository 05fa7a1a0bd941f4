"""The camera PPO learner's time per batch: one CNN shared by the actor and the value network against two, on one
torch thread and on every CPU, side by side in one run.

    python benchmarks/ppo_camera_learner.py [--minibatches 20] [--rounds 3] [--distribution beta]

Each side builds ``+exp=ppo_steer_camera``'s networks (seed 003's CNN on 3 x 50 x 50 frames, one steering
action, TorchRL's ClipPPOLoss as :func:`racer.training.builders.build_ppo` makes it, Adam 3e-4) and times
``--minibatches`` gradient steps of 128 random transitions (what :meth:`racer.training.on_policy.PPOTrainer.learn`
runs 80 of per 1,024-step batch: 10 epochs of 8 minibatches). The sides:

- ``two CNNs, 1 thread``: the value network with its own CNN (``model.share_cnn=false``), one thread (the
  run's ``threads``; the preset before ``collector.update_threads=0``);
- ``two CNNs, all CPUs``, ``shared, 1 thread``, and ``shared, all CPUs`` (the preset:
  ``model.share_cnn=true collector.update_threads=0``).

Measured alternately in rounds to share the machine's noise; the medians are printed as seconds per 1,024-step
batch and as ratios. The summary line ``ppo camera learner: preset X of before`` is the preset's time over the
first side's.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from racer.models.ppo import make_ppo_actor, make_shared_value, make_value

IMAGE_SHAPE, BATCH, MINIBATCHES_PER_BATCH = (3, 50, 50), 128, 80


def make_loss(shared: bool, distribution: str) -> ClipPPOLoss:
    actor = make_ppo_actor(32, 1, distribution, image_shape=IMAGE_SHAPE, share_features=shared)
    critic = make_shared_value(actor)[0] if shared else make_value(32, image_shape=IMAGE_SHAPE)
    return ClipPPOLoss(actor, critic, clip_epsilon=0.1, entropy_bonus=True, entropy_coeff=0.0, critic_coeff=0.5,
                       loss_critic_type="l2")  # fmt: skip


def minibatch(seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "image": torch.rand(BATCH, *IMAGE_SHAPE, generator=g),
        "action": torch.rand(BATCH, 1, generator=g) * 2 - 1,
        "action_log_prob": torch.zeros(BATCH),
        "advantage": torch.randn(BATCH, 1, generator=g),
        "value_target": torch.randn(BATCH, 1, generator=g),
    }, [BATCH])  # fmt: skip


def seconds_per_step(loss: ClipPPOLoss, opt: torch.optim.Optimizer, td: TensorDict, steps: int, threads: int) -> float:
    """The mean wall time of one gradient step, over ``steps`` after two warm-up steps."""
    torch.set_num_threads(threads)
    for i in range(steps + 2):
        if i == 2:
            start = time.perf_counter()
        out = loss(td)
        opt.zero_grad(set_to_none=True)
        (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).backward()
        torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
        opt.step()
    return (time.perf_counter() - start) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minibatches", type=int, default=20, help="gradient steps timed per side and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--distribution", default="beta")
    a = ap.parse_args()
    cpus = len(os.sched_getaffinity(0))
    torch.manual_seed(0)
    td = minibatch()
    sides = {}
    for shared in (False, True):
        loss = make_loss(shared, a.distribution)
        opt = torch.optim.Adam(loss.parameters(), lr=3e-4)
        name = "shared" if shared else "two CNNs"
        sides[f"{name}, 1 thread"] = (loss, opt, 1)
        sides[f"{name}, all CPUs"] = (loss, opt, cpus)
    times: dict[str, list[float]] = {k: [] for k in sides}
    for r in range(a.rounds):
        for name, (loss, opt, threads) in sides.items():
            times[name].append(seconds_per_step(loss, opt, td, a.minibatches, threads))
        print(f"round {r + 1}/{a.rounds} done", flush=True)
    before = statistics.median(times["two CNNs, 1 thread"])
    print(f"{a.distribution} head, {cpus} CPUs, {a.minibatches} minibatches of {BATCH} x {a.rounds} rounds:")
    for name, ts in times.items():
        m = statistics.median(ts)
        print(f"  {name:20s} {m * 1e3:7.1f} ms a minibatch, {m * MINIBATCHES_PER_BATCH:5.1f} s a 1,024-step batch, "
              f"{m / before:.2f} of before")  # fmt: skip
    print(f"ppo camera learner: preset {statistics.median(times['shared, all CPUs']) / before:.2f} of before")


if __name__ == "__main__":
    main()
