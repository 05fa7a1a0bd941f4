"""SAC gradient steps per second on the CPU: racer's TorchRL SAC beside Stable-Baselines3's, in one run.

    pip install stable-baselines3      # benchmark-only dependency
    python benchmarks/sac_updates.py [--steps 300] [--rounds 3] [--batch 256] [--threads 1 2] [--no-compile]
                                     [--device cpu] [--profile]

Every side trains seed 004's shapes (observation 32, action 2, actor and twin
critics 256-256-128, batch 256, Adam 3e-4, automatic entropy, tau 0.005) from a
buffer of 10,000 random transitions, every side under the same torch thread
count: 1 (the trainer's, since TORCS shares the cores) and then 2 (this
machine's cores, torch's default here) by default, each in its own process
(``--threads 0``: torch's default). The sides:

- ``racer before``: the update loop as it was (``buffer.sample()``, TorchRL's
  SACLoss, three Adam, ``SoftUpdate.step()``), for the before/after ratio;
- ``racer eager``: :class:`racer.training.update.SACUpdate` with compile off, the
  trainer's default (its numbers equal the loop before's bit for bit);
- ``racer``: SACUpdate compiled (``torch.compile``, fused Adam), the trainer's
  ``loss.compile=true``; ``--no-compile`` makes it the eager one;
- ``racer no LayerNorm``: the same with the LayerNorms taken out, the shapes of
  SB3's MlpPolicy, which has none: the like-for-like ratio;
- ``Stable-Baselines3``: SB3's SAC (``MlpPolicy``, net_arch 256-256-128).

Measured alternately in rounds to share the machine's noise; the medians, the
compile warm-up (the first steps' wall time) and the ratios are printed. The
summary line ``racer / SB3 = X`` is the compiled racer against SB3.
``--profile`` adds torch.profiler's table of the ``racer`` side.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from racer.losses import SACLoss, soft_update
from racer.models.actor_critic import make_actor, make_critic
from racer.training.builders import make_optimisers
from racer.training.update import SACUpdate

OBS, ACT, BUFFER = 32, 2, 10_000


def random_transitions(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.standard_normal((n, OBS), dtype=np.float32),
        "next_obs": rng.standard_normal((n, OBS), dtype=np.float32),
        "action": rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
        "reward": rng.standard_normal((n, 1), dtype=np.float32),
        "done": np.zeros((n, 1), dtype=bool),
    }


def without_layernorm(module: nn.Module) -> nn.Module:
    """``module`` with every LayerNorm replaced by an identity (SB3's MlpPolicy shapes)."""
    for name, child in module.named_children():
        if isinstance(child, nn.LayerNorm):
            setattr(module, name, nn.Identity())
        else:
            without_layernorm(child)
    return module


def racer_buffer(data: dict[str, np.ndarray], batch: int) -> TensorDictReplayBuffer:
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(BUFFER), batch_size=batch)
    n = len(data["obs"])
    buffer.extend(
        TensorDict(
            {
                "observation": torch.from_numpy(data["obs"]),
                "action": torch.from_numpy(data["action"]),
                "next": {
                    "observation": torch.from_numpy(data["next_obs"]),
                    "reward": torch.from_numpy(data["reward"]),
                    "done": torch.from_numpy(data["done"]),
                    "terminated": torch.from_numpy(data["done"]),
                },
            },
            batch_size=[n],
        )
    )
    return buffer


def racer_loss(layernorm: bool = True) -> SACLoss:
    actor, critic = make_actor(OBS), make_critic(OBS)
    if not layernorm:
        actor, critic = without_layernorm(actor), without_layernorm(critic)
    return SACLoss(actor, critic)


class RacerBefore:
    """The update loop before racer.training.update (kept here for the before/after ratio)."""

    def __init__(self, data: dict[str, np.ndarray], batch: int, layernorm: bool = True) -> None:
        self.loss = racer_loss(layernorm)
        self.updater = soft_update(self.loss)
        self.optimisers = tuple(make_optimisers(self.loss, 3e-4, fixed_alpha=False).values())
        self.buffer = racer_buffer(data, batch)

    def train(self, steps: int) -> None:
        for _ in range(steps):
            out = self.loss(self.buffer.sample())
            for opt in self.optimisers:
                opt.zero_grad()
            (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
            for opt in self.optimisers:
                opt.step()
            self.updater.step()


class RacerSAC:
    """racer's update step (the trainer's): SACUpdate, compiled or not."""

    def __init__(
        self, data: dict[str, np.ndarray], batch: int, compile: bool, layernorm: bool = True, device: str = "cpu"
    ) -> None:
        self.device = torch.device(device)
        self.loss = racer_loss(layernorm).to(self.device)
        optimisers = make_optimisers(self.loss, 3e-4, fixed_alpha=False, fused=compile)
        self.learner = SACUpdate(self.loss, optimisers, soft_update(self.loss), batch, compile=compile, device=device)
        self.buffer = racer_buffer(data, batch)

    def train(self, steps: int) -> None:
        for _ in range(steps):
            self.learner(self.buffer)
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)


class SB3SAC:
    def __init__(self, data: dict[str, np.ndarray], batch: int) -> None:
        import gymnasium as gym
        from stable_baselines3 import SAC
        from stable_baselines3.common.logger import Logger

        class Dummy(gym.Env):
            observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS,), np.float32)
            action_space = gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32)

            def reset(self, *, seed=None, options=None):
                return np.zeros(OBS, np.float32), {}

            def step(self, action):
                return np.zeros(OBS, np.float32), 0.0, False, False, {}

        self.model = SAC(
            "MlpPolicy", Dummy(), batch_size=batch, buffer_size=BUFFER, learning_rate=3e-4, tau=0.005, gamma=0.99,
            policy_kwargs={"net_arch": [256, 256, 128]}, device="cpu", verbose=0,
        )  # fmt: skip
        self.model.set_logger(Logger(folder=None, output_formats=[]))  # no SB3-<date> folder in /tmp
        self.model._setup_learn(total_timesteps=1)
        for i in range(len(data["obs"])):
            self.model.replay_buffer.add(
                data["obs"][i], data["next_obs"][i], data["action"][i], data["reward"][i], data["done"][i], [{}]
            )

    def train(self, steps: int) -> None:
        self.model.train(gradient_steps=steps, batch_size=self.model.batch_size)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="gradient steps per round and side")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2],
                        help="torch threads, every side (0 = torch's default); several: one run each, in a fresh process "
                             "(inductor's kernels keep the thread count they were compiled with)")  # fmt: skip
    parser.add_argument("--no-compile", dest="compile", action="store_false", help="the racer sides uncompiled")
    parser.add_argument("--device", default="cpu", help="the racer learner's device (cuda: a GPU learner)")
    parser.add_argument("--profile", action="store_true", help="torch.profiler's table of the racer side")
    args = parser.parse_args()
    if len(args.threads) > 1:
        common = ["--steps", str(args.steps), "--rounds", str(args.rounds), "--batch", str(args.batch)]
        common += ["--device", args.device]
        common += [] if args.compile else ["--no-compile"]
        common += ["--profile"] if args.profile else []
        for threads in args.threads:
            subprocess.run([sys.executable, __file__, *common, "--threads", str(threads)], check=True)
        return
    if args.threads[0]:
        torch.set_num_threads(args.threads[0])
    torch.manual_seed(0)
    data = random_transitions(BUFFER)
    sides = {
        "racer before": RacerBefore(data, args.batch),
        "racer eager": RacerSAC(data, args.batch, compile=False, device=args.device),
        "racer": RacerSAC(data, args.batch, compile=args.compile, device=args.device),
        "racer no LayerNorm": RacerSAC(data, args.batch, compile=args.compile, layernorm=False, device=args.device),
        "Stable-Baselines3": SB3SAC(data, args.batch),
    }
    if not args.compile:
        del sides["racer eager"]  # the same as "racer"
    warmup: dict[str, float] = {}
    for name, side in sides.items():
        t0 = time.perf_counter()
        side.train(20)  # warm-up (the compiled sides compile here)
        warmup[name] = time.perf_counter() - t0
    rates: dict[str, list[float]] = {name: [] for name in sides}
    for _ in range(args.rounds):
        for name, side in sides.items():
            t0 = time.perf_counter()
            side.train(args.steps)
            rates[name].append(args.steps / (time.perf_counter() - t0))
    what = "compiled (torch.compile, fused Adam)" if args.compile else "eager"
    print(f"SAC gradient steps/s, batch {args.batch}, torch threads {torch.get_num_threads()} (every side), "
          f"{args.rounds} rounds of {args.steps} steps each side (median); racer {what} on {args.device}")  # fmt: skip
    med = {name: statistics.median(r) for name, r in rates.items()}
    for name, r in med.items():
        print(f"  {name:<20} {r:8.1f}   rounds: {', '.join(f'{x:.1f}' for x in rates[name])}   "
              f"first 20 steps {warmup[name]:.1f} s")  # fmt: skip
    racer, before, sb3 = med["racer"], med["racer before"], med["Stable-Baselines3"]
    print(f"  racer / racer before = {racer / before:.2f}   (after / before)")
    print(f"  racer before / SB3 = {before / sb3:.2f}")
    like = med["racer no LayerNorm"] / sb3
    print(f"  racer no LayerNorm / SB3 = {like:.2f}   (like for like: no LayerNorm either side)")
    print(f"  racer / SB3 = {racer / sb3:.2f}", flush=True)
    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            sides["racer"].train(50)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25), flush=True)


if __name__ == "__main__":
    main()
