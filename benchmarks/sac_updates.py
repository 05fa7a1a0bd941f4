"""SAC gradient steps per second on the CPU: racer's TorchRL SAC beside Stable-Baselines3's, in one run.

    pip install stable-baselines3      # benchmark-only dependency
    python benchmarks/sac_updates.py [--steps 300] [--batch 256] [--threads 0]

Both sides train seed 004's shapes (observation 32, action 2, actor and twin
critics 256-256-128, batch 256, Adam 3e-4, automatic entropy, tau 0.005) from a
buffer of 10,000 random transitions. racer's networks carry LayerNorm after
every hidden layer (Table 4); SB3's MlpPolicy has none, which makes its step
slightly cheaper, so the ratio is conservative. Reported: updates per second
of each and racer / SB3, measured alternately in rounds to share the machine's
noise.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from racer.losses import SACLoss, soft_update
from racer.models.actor_critic import make_actor, make_critic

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


class RacerSAC:
    def __init__(self, data: dict[str, np.ndarray], batch: int) -> None:
        self.loss = SACLoss(make_actor(OBS), make_critic(OBS))
        self.updater = soft_update(self.loss)
        self.opt_actor = torch.optim.Adam(self.loss.actor_network_params.values(True, True), lr=3e-4)
        self.opt_critic = torch.optim.Adam(self.loss.qvalue_network_params.values(True, True), lr=3e-4)
        self.opt_alpha = torch.optim.Adam([self.loss.log_alpha], lr=3e-4)
        self.optimisers = (self.opt_critic, self.opt_actor, self.opt_alpha)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(BUFFER), batch_size=batch)
        n = len(data["obs"])
        self.buffer.extend(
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

    def train(self, steps: int) -> None:
        for _ in range(steps):
            out = self.loss(self.buffer.sample())
            for opt in self.optimisers:
                opt.zero_grad()
            # one backward over the sum (the actor term reads the critics through a detached copy)
            (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
            for opt in self.optimisers:
                opt.step()
            self.updater.step()


class SB3SAC:
    def __init__(self, data: dict[str, np.ndarray], batch: int) -> None:
        import gymnasium as gym
        from stable_baselines3 import SAC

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
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    data = random_transitions(BUFFER)
    sides = {"racer (TorchRL)": RacerSAC(data, args.batch), "Stable-Baselines3": SB3SAC(data, args.batch)}
    for side in sides.values():
        side.train(20)  # warm-up
    rates: dict[str, list[float]] = {name: [] for name in sides}
    for _ in range(args.rounds):
        for name, side in sides.items():
            t0 = time.perf_counter()
            side.train(args.steps)
            rates[name].append(args.steps / (time.perf_counter() - t0))
    print(f"SAC gradient steps/s, batch {args.batch}, torch threads {torch.get_num_threads()}, "
          f"{args.rounds} rounds of {args.steps} steps each side (median)")  # fmt: skip
    med = {name: statistics.median(r) for name, r in rates.items()}
    for name, r in med.items():
        print(f"  {name:<20} {r:8.1f}   rounds: {', '.join(f'{x:.1f}' for x in rates[name])}")
    racer, sb3 = med["racer (TorchRL)"], med["Stable-Baselines3"]
    print(f"  racer / SB3 = {racer / sb3:.2f}")


if __name__ == "__main__":
    main()
