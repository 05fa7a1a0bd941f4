"""Ticks per second over real headless TORCS, side by side in one run.

    python benchmarks/env_throughput.py [--episodes 4] [--ticks 2000]

Every measurement runs the same schedule on a fresh TORCS instance: EPISODES
standing starts of TICKS ticks each, with one constant command (the car held
on the grid with the brake, so every variant simulates the same physics), and
a restart between episodes. Measured, in this order:

  bare        a minimal stdlib loop (socket.sendto / recvfrom) over the same server
  client      racer's ScrClient alone (parsing, draining, stale counting)
  env         TorcsEnv.rollout with a constant policy (TorchRL step, specs, reward)
  env+stack   the same through the full transform stack in training mode (driving aids,
              Table 1's vector, previous-steer noise, EpisodeStats), the policy's
              2-dim action constant (full brake)
  env loop    TorcsEnv stepped as racer's trainers step it: env.step, then racer.envs.step.advance
              (TorchRL's rollout also clones and stacks every step for its output)
  stack loop  the same through the full transform stack
  bare x2     two bare loops at once, in two processes, on two instances
  env x2      ParallelEnv of two TorcsEnv at once (policy in the main process); its parent
              spin-polls shared-memory flags for the workers' replies, a core's worth of busy
              waiting that TORCS and the workers need on a 2-core machine
  env x2 pipe the same with use_buffers=False: the parent blocks on the workers' pipes
  env[2]      TorcsEnv(num_envs=2): two instances batched in one process
  env[4]      TorcsEnv(num_envs=4)
  env[8]      TorcsEnv(num_envs=8)
  collector   TorchRL's Collector over one TorcsEnv (frames per batch = TICKS)
  coll. x2    MultiSyncCollector over two TorcsEnv, one worker process each

and reset() wall time of TorcsEnv. Prints a table with ratios; take figures
from one run only (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing as mp
import socket
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.envs import ParallelEnv, TransformedEnv

from racer.envs import TerminationConfig, TorcsEnv
from racer.envs.step import advance
from racer.envs.torcs.client import ScrClient
from racer.envs.torcs.instance import TorcsInstance, port_is_free
from racer.protocol import Command, format_command, format_identify
from racer.envs.torcs.race_file import RaceConfig
from racer.transforms import build_transforms

COMMAND = Command(accel=0.0, brake=1.0, gear=0, steer=0.0)
# The benchmark holds the car still: the stuck and time-limit predicates would end its episodes.
NO_END = TerminationConfig(stuck_ticks=10**9, max_ticks=0)


def free_ports(n: int, start: int = 3500) -> list[int]:
    """The first run of n consecutive free UDP ports from ``start`` (a batched env needs consecutive ones)."""
    for p in range(start, start + 400):
        if all(port_is_free(p + i) for i in range(n)):
            return list(range(p, p + n))
    raise RuntimeError(f"no {n} consecutive free UDP ports in {start}-{start + 400}")


def bare_loop(port: int, episodes: int, ticks: int) -> tuple[int, float]:
    """Minimal stdlib client: identify, exchange, restart with meta 1. Returns (ticks, seconds)."""
    ident, cmd = format_identify(), format_command(COMMAND)
    restart = format_command(Command(meta=1))
    with TorcsInstance(RaceConfig(), port=port), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        addr = ("127.0.0.1", port)

        def identify() -> None:
            s.settimeout(0.05)
            while True:
                s.sendto(ident, addr)
                try:
                    if s.recvfrom(65536)[0].startswith(b"***identified***"):
                        break
                except (TimeoutError, ConnectionRefusedError):
                    time.sleep(0.02)
            s.settimeout(5.0)
            s.recvfrom(65536)  # first sensor message

        identify()
        t0 = time.perf_counter()
        for e in range(episodes):
            if e:
                s.sendto(restart, addr)
                while not s.recvfrom(65536)[0].startswith(b"***restart***"):
                    pass
                identify()
            for _ in range(ticks):
                s.sendto(cmd, addr)
                s.recvfrom(65536)
        return episodes * ticks, time.perf_counter() - t0


def client_loop(port: int, episodes: int, ticks: int) -> tuple[int, float]:
    with TorcsInstance(RaceConfig(), port=port), ScrClient(port) as client:
        client.identify()
        t0 = time.perf_counter()
        for e in range(episodes):
            if e:
                client.restart()
            for _ in range(ticks):
                client.exchange(COMMAND)
        return episodes * ticks, time.perf_counter() - t0


def constant_policy(batch: tuple[int, ...] = ()):
    cmd = TensorDict(
        command=TensorDict(
            accel=torch.full(batch + (1,), COMMAND.accel),
            brake=torch.full(batch + (1,), COMMAND.brake),
            steer=torch.full(batch + (1,), COMMAND.steer),
            clutch=torch.full(batch + (1,), COMMAND.clutch),
            gear=torch.full(batch + (1,), COMMAND.gear),
            batch_size=batch,
        ),
        batch_size=batch,
    )

    def policy(tensordict):
        return tensordict.update(cmd)

    return policy


def _bench_env(port: int, num_envs: int | None, stack: bool):
    """(env, policy): a TorcsEnv with the constant command, or through the stack with a full-brake action."""
    env = TorcsEnv(port=port, termination=NO_END, num_envs=num_envs)
    if not stack:
        return env, constant_policy(tuple(env.batch_size))
    env = TransformedEnv(env, build_transforms())
    env.transform.train()
    brake = torch.tensor([0.0, -1.0])

    def policy(tensordict):
        return tensordict.set("action", brake)

    return env, policy


def env_rollout(
    port: int, episodes: int, ticks: int, num_envs: int | None = None, stack: bool = False
) -> tuple[int, float, list[float]]:
    """TorcsEnv.rollout per episode; with num_envs, one batched env over that many instances; with
    ``stack``, through ``build_transforms()`` in training mode."""
    env, policy = _bench_env(port, num_envs, stack)
    resets = []
    try:
        env.reset()
        t0 = time.perf_counter()
        for _ in range(episodes):
            r0 = time.perf_counter()
            td = env.reset()
            resets.append(time.perf_counter() - r0)
            env.rollout(ticks, policy, auto_reset=False, tensordict=td)
        return (num_envs or 1) * episodes * ticks, time.perf_counter() - t0, resets
    finally:
        env.close()


def env_loop(port: int, episodes: int, ticks: int, stack: bool = False) -> tuple[int, float]:
    """The trainers' loop: ``td = advance(env.step(policy(td)))`` per tick, a reset per episode."""
    env, policy = _bench_env(port, None, stack)
    try:
        env.reset()
        t0 = time.perf_counter()
        for _ in range(episodes):
            td = env.reset()
            for _ in range(ticks):
                td = advance(env.step(policy(td)))
        return episodes * ticks, time.perf_counter() - t0
    finally:
        env.close()


def parallel_env_rollout(ports: list[int], episodes: int, ticks: int, use_buffers: bool = True) -> tuple[int, float]:
    makers = [functools.partial(TorcsEnv, port=p, termination=NO_END) for p in ports]
    env = ParallelEnv(len(ports), makers, use_buffers=use_buffers)
    policy = constant_policy((len(ports),))
    try:
        env.reset()
        t0 = time.perf_counter()
        for _ in range(episodes):
            env.rollout(ticks, policy)  # resets at the start of each rollout
        return len(ports) * episodes * ticks, time.perf_counter() - t0
    finally:
        env.close()


class _ConstantCommand(torch.nn.Module):
    """The benchmark's command as a module, for the collectors (which need a TensorDictModule)."""

    def forward(self, angle: torch.Tensor):
        zero = torch.zeros_like(angle)
        return zero + COMMAND.accel, zero + COMMAND.brake, zero + COMMAND.steer, zero, (zero + COMMAND.gear).long()


def collect(ports: list[int], episodes: int, ticks: int) -> tuple[int, float]:
    """Frames per second of TorchRL's collectors: Collector for one port, MultiSyncCollector for several."""
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector, MultiSyncCollector

    policy = TensorDictModule(
        _ConstantCommand(), in_keys=[("scr", "angle")], out_keys=[("command", k) for k in ("accel", "brake", "steer", "clutch", "gear")]
    )
    makers = [functools.partial(TorcsEnv, port=p, termination=NO_END) for p in ports]
    per_batch = ticks * len(ports)
    total = per_batch * (episodes + 1)
    if len(ports) == 1:
        collector = Collector(makers[0], policy, frames_per_batch=per_batch, total_frames=total)
    else:
        collector = MultiSyncCollector(makers, policy, frames_per_batch=per_batch, total_frames=total)
    try:
        batches = iter(collector)
        next(batches)  # start-up: worker processes, TORCS, the first batch
        t0 = time.perf_counter()
        frames = sum(batch.numel() for batch in batches)
        return frames, time.perf_counter() - t0
    finally:
        collector.shutdown()


def _bare_worker(args):
    return bare_loop(*args)


def two_bare(ports: list[int], episodes: int, ticks: int) -> tuple[int, float]:
    with mp.get_context("fork").Pool(2) as pool:
        results = pool.map(_bare_worker, [(p, episodes, ticks) for p in ports])
    # aggregate rate: all ticks over the slower of the two loops' own timed spans
    return sum(n for n, _ in results), max(t for _, t in results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--ticks", type=int, default=2000)
    args = parser.parse_args()
    e, n = args.episodes, args.ticks
    ports = free_ports(8)

    bare_loop(ports[0], 1, n)  # warm-up (first TORCS start, CPU clocks); not reported
    rows = {}
    rows["bare"] = bare_loop(ports[0], e, n)
    rows["client"] = client_loop(ports[0], e, n)
    ticks, secs, resets = env_rollout(ports[0], e, n)
    rows["env"] = (ticks, secs)
    rows["env+stack"] = env_rollout(ports[0], e, n, stack=True)[:2]
    rows["env loop"] = env_loop(ports[0], e, n)
    rows["stack loop"] = env_loop(ports[0], e, n, stack=True)
    rows["bare x2"] = two_bare(ports[:2], e, n)
    rows["env x2"] = parallel_env_rollout(ports[:2], e, n)
    rows["env x2 pipe"] = parallel_env_rollout(ports[:2], e, n, use_buffers=False)
    rows["env[2]"] = env_rollout(ports[0], e, n, num_envs=2)[:2]
    rows["env[4]"] = env_rollout(ports[0], e, n, num_envs=4)[:2]
    rows["env[8]"] = env_rollout(ports[0], e, n, num_envs=8)[:2]
    rows["collector"] = collect(ports[:1], e, n)
    rows["coll. x2"] = collect(ports[:2], e, n)

    rate = {k: t / s for k, (t, s) in rows.items()}
    print(f"schedule: {e} episodes x {n} ticks per instance, constant command, restart between episodes")
    print(f"{'variant':<12} {'ticks':>8} {'seconds':>8} {'ticks/s':>9}  ratio")
    ratios = {
        "bare": "1.00 (reference)",
        "client": f"{rate['client'] / rate['bare']:.2f} of bare",
        "env": f"{rate['env'] / rate['bare']:.2f} of bare",
        "env+stack": f"{rate['env+stack'] / rate['bare']:.2f} of bare",
        "env loop": f"{rate['env loop'] / rate['bare']:.2f} of bare",
        "stack loop": f"{rate['stack loop'] / rate['bare']:.2f} of bare",
        "bare x2": f"{rate['bare x2'] / rate['bare']:.2f} x one bare",
        "env x2": f"{rate['env x2'] / rate['env']:.2f} x one env",
        "env x2 pipe": f"{rate['env x2 pipe'] / rate['env']:.2f} x one env",
        "env[2]": f"{rate['env[2]'] / rate['env']:.2f} x one env, {rate['env[2]'] / rate['bare']:.2f} of bare",
        "env[4]": f"{rate['env[4]'] / rate['env']:.2f} x one env, {rate['env[4]'] / rate['bare']:.2f} of bare",
        "env[8]": f"{rate['env[8]'] / rate['env']:.2f} x one env, {rate['env[8]'] / rate['bare']:.2f} of bare",
        "collector": f"{rate['collector'] / rate['bare']:.2f} of bare",
        "coll. x2": f"{rate['coll. x2'] / rate['collector']:.2f} x one collector",
    }
    for k, (t, s) in rows.items():
        print(f"{k:<12} {t:>8} {s:>8.2f} {rate[k]:>9.0f}  {ratios[k]}")
    print(
        f"TorcsEnv.reset(): mean {statistics.mean(resets) * 1000:.1f} ms, "
        f"max {max(resets) * 1000:.1f} ms over {len(resets)} resets"
    )


if __name__ == "__main__":
    main()
