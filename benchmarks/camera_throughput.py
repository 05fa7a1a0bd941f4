"""Ticks per second of rendering instances (env.camera) beside the console env, side by side in one run.

    python benchmarks/camera_throughput.py [--episodes 3] [--ticks 1000]

Every variant runs the same schedule on a fresh TORCS instance: EPISODES standing starts of TICKS ticks each
with one constant command (the car held on the grid with the brake), a restart between episodes, through
``TorcsEnv`` stepped as racer's trainers step it (``env.step`` then ``racer.envs.step.advance``). Measured:

  console       TorcsEnv without a camera (TORCS's console race)
  rgb 160x120   a rendering instance, the chase view (the issue's target size)
  rgbd 160x120  the same with the depth buffer
  rgb 50x50     seed 003's input size
  rgb[2]        TorcsEnv(num_envs=2) of two 160 x 120 rendering instances, batched in one process

and the wall time of a rendering instance's first reset (Xvfb, TORCS's menus, the race) and of its later ones
(the results screen, the next race of the list). Prints a table with ratios; take figures from one run only
(the machine is shared and noisy). Summary lines: ``camera 160x120: N ticks/s, X of console`` and
``camera[2]: X x one camera env``.
"""

from __future__ import annotations

import argparse
import time

from racer.envs import TerminationConfig, TorcsEnv
from racer.envs.step import advance
from racer.envs.torcs.camera import CameraConfig
from racer.envs.torcs.instance import port_is_free

# the car is held still: the stuck and time-limit predicates would end its episodes
NO_END = TerminationConfig(stuck_ticks=10**9, max_ticks=0)


def free_ports(n: int, start: int = 3560) -> list[int]:
    ports, p = [], start
    while len(ports) < n:
        if port_is_free(p):
            ports.append(p)
        p += 1
    return ports


def brake(td):
    """The grid command: full brake in neutral."""
    command = td.get("command", None)
    if command is None:
        return td
    for name, value in (("accel", 0.0), ("brake", 1.0), ("steer", 0.0), ("clutch", 0.0), ("gear", 0)):
        command.get(name).fill_(value)
    return td


def measure(port: int, camera: CameraConfig | None, episodes: int, ticks: int, num_envs: int | None = None):
    """(ticks stepped, seconds, first reset s, mean later reset s) of one variant."""
    env = TorcsEnv(port=port, camera=camera, termination=NO_END, num_envs=num_envs)
    try:
        action = env.action_spec.zero()
        brake(action)
        t0 = time.perf_counter()
        td = env.reset()
        first = time.perf_counter() - t0
        resets, stepped, seconds = [], 0, 0.0
        for episode in range(episodes):
            if episode:
                t0 = time.perf_counter()
                td = env.reset()
                resets.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for _ in range(ticks):
                td = advance(env.step(td.update(action)))
            seconds += time.perf_counter() - t0
            stepped += ticks * (num_envs or 1)
        return stepped, seconds, first, (sum(resets) / len(resets) if resets else float("nan"))
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--ticks", type=int, default=1000)
    args = parser.parse_args()
    big = CameraConfig(width=160, height=120)
    variants = {
        "console": (None, None),
        "rgb 160x120": (big, None),
        "rgbd 160x120": (CameraConfig(width=160, height=120, depth=True), None),
        "rgb 50x50": (CameraConfig(width=50, height=50), None),
        "rgb[2]": (big, 2),
    }
    ports = free_ports(2)
    rows = {}
    for name, (camera, n) in variants.items():
        rows[name] = measure(ports[0], camera, args.episodes, args.ticks, n)
    rate = {k: t / s for k, (t, s, _, _) in rows.items()}
    print(f"schedule: {args.episodes} episodes x {args.ticks} ticks per instance, the car held on the grid")
    print(f"{'variant':<13} {'ticks':>7} {'seconds':>8} {'ticks/s':>8} {'1st reset':>9} {'reset':>6}  ratio")
    for k, (t, s, first, later) in rows.items():
        ratio = "" if k == "console" else f"{rate[k] / rate['console']:.2f} of console"
        if k == "rgb[2]":
            ratio = f"{rate[k] / rate['rgb 160x120']:.2f} x one camera env, " + ratio
        print(f"{k:<13} {t:>7} {s:>8.2f} {rate[k]:>8.0f} {first:>8.2f}s {later:>5.2f}s  {ratio}")
    print(f"camera 160x120: {rate['rgb 160x120']:.0f} ticks/s, {rate['rgb 160x120'] / rate['console']:.2f} of console")
    print(f"camera[2]: {rate['rgb[2]'] / rate['rgb 160x120']:.2f} x one camera env")


if __name__ == "__main__":
    main()
