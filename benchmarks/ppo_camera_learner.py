"""The camera PPO learner's time per batch: one CNN shared by the actor and the value network against two, on one
torch thread and on every CPU, side by side in one run.

    python benchmarks/ppo_camera_learner.py [--minibatches 20] [--rounds 3] [--distribution beta]

Each side builds ``+exp=ppo_steer_camera``'s networks and loss with :func:`racer.training.builders.build_ppo`
from the preset's settings (seed 003's CNN on 3 x 50 x 50 frames, one steering action, ClipPPOLoss, Adam 3e-4)
and times ``--minibatches`` of :func:`racer.training.on_policy.gradient_step` on 128 random transitions (what
:meth:`racer.training.on_policy.PPOTrainer.learn` runs 80 of per 1,024-step batch: 10 epochs of 8 minibatches).
The sides:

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

from racer.training.builders import build_ppo
from racer.training.on_policy import gradient_step
from racer.training.resolve import compose_settings


def preset(shared: bool, distribution: str):
    """The preset's settings (``+exp=ppo_steer_camera``) with ``model.share_cnn=shared``."""
    return compose_settings("+exp=ppo_steer_camera", f"model.distribution={distribution}",
                            f"model.share_cnn={str(shared).lower()}")  # fmt: skip


def minibatch(s, seed: int = 0) -> TensorDict:
    """``loss.minibatch_size`` random transitions of the images and actions the run ``s``'s actor reads and
    writes."""
    g = torch.Generator().manual_seed(seed)
    size, image, act = s.loss.minibatch_size, s.transforms.image_shape(s.env.camera), s.transforms.action_size
    return TensorDict({
        "image": torch.rand(size, *image, generator=g),
        "action": torch.rand(size, act, generator=g) * 2 - 1,
        "action_log_prob": torch.zeros(size),
        "advantage": torch.randn(size, 1, generator=g),
        "value_target": torch.randn(size, 1, generator=g),
    }, [size])  # fmt: skip


class Side:
    """One side: the preset's loss, its Adam and a minibatch, stepped on ``threads`` torch threads."""

    def __init__(self, shared: bool, distribution: str, threads: int) -> None:
        s = preset(shared, distribution)
        self.p, self.threads = s.loss, threads
        self.loss = build_ppo(s)[1]
        self.opt = torch.optim.Adam(self.loss.parameters(), lr=self.p.lr)
        self.td = minibatch(s)

    def seconds_per_step(self, steps: int) -> float:
        """The mean wall time of one gradient step, over ``steps`` after two warm-up steps."""
        torch.set_num_threads(self.threads)
        for i in range(steps + 2):
            if i == 2:
                start = time.perf_counter()
            gradient_step(self.loss, self.opt, self.td, self.p.max_grad_norm)
        return (time.perf_counter() - start) / steps

    @property
    def per_batch(self) -> int:
        """Gradient steps a collected batch gets (epochs x minibatches)."""
        return self.p.epochs * (self.p.frames_per_batch // self.p.minibatch_size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minibatches", type=int, default=20, help="gradient steps timed per side and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--distribution", default="beta")
    a = ap.parse_args()
    cpus = len(os.sched_getaffinity(0))
    torch.manual_seed(0)
    sides = {f"{'shared' if shared else 'two CNNs'}, {label}": Side(shared, a.distribution, threads)
             for shared in (False, True) for label, threads in (("1 thread", 1), ("all CPUs", cpus))}  # fmt: skip
    times: dict[str, list[float]] = {k: [] for k in sides}
    for r in range(a.rounds):
        for name, side in sides.items():
            times[name].append(side.seconds_per_step(a.minibatches))
        print(f"round {r + 1}/{a.rounds} done", flush=True)
    before = statistics.median(times["two CNNs, 1 thread"])
    first = next(iter(sides.values()))
    print(f"{a.distribution} head, {cpus} CPUs, {a.minibatches} minibatches of {first.p.minibatch_size} x "
          f"{a.rounds} rounds:")  # fmt: skip
    for name, ts in times.items():
        m = statistics.median(ts)
        print(f"  {name:20s} {m * 1e3:7.1f} ms a minibatch, {m * first.per_batch:5.1f} s a "
              f"{first.p.frames_per_batch:,}-step batch, {m / before:.2f} of before")  # fmt: skip
    print(f"ppo camera learner: preset {statistics.median(times['shared, all CPUs']) / before:.2f} of before")


if __name__ == "__main__":
    main()
