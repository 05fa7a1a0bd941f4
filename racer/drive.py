"""``python -m racer.drive``: drive laps with the simple scripted driver through TorcsEnv.

Prints each completed lap's time and the episode's end, e.g.

    python -m racer.drive --laps 2 --track corkscrew --port 3001

A smoke test of the whole stack (TORCS, scr_server, client, TorcsEnv) and an
example of driving a policy; the learning entry points build on the same env.
"""

from __future__ import annotations

import argparse

from torchrl.envs import TransformedEnv

from racer.envs import EndReason, RaceConfig, TorcsEnv
from racer.envs.simple_driver import SimpleDriver
from racer.keys import END_REASON, EPISODE, LAP_TIME, SCR
from racer.transforms import EpisodeStats


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m racer.drive", description=__doc__.splitlines()[0])
    parser.add_argument("--laps", type=int, default=1, help="laps to drive (default 1)")
    parser.add_argument("--track", default="corkscrew")
    parser.add_argument("--category", default="road")
    parser.add_argument("--car", default="car1-ow1")
    parser.add_argument("--port", type=int, default=3001, help="UDP port of the SCR driver")
    args = parser.parse_args(argv)
    if args.laps < 1:
        parser.error(f"--laps {args.laps}: drive at least one lap")

    race = RaceConfig(track=args.track, category=args.category, car=args.car, laps=args.laps + 1)
    env = TransformedEnv(TorcsEnv(race=race, port=args.port), EpisodeStats())
    driver = SimpleDriver()
    try:
        td = env.reset()
        laps = 0
        top_speed = 0.0
        while True:
            td = env.step(driver(td))
            nxt = td["next"]
            top_speed = max(top_speed, nxt[SCR, "speedX"].item())
            if nxt[LAP_TIME].item() > 0:
                laps += 1
                lap, damage = nxt[LAP_TIME].item(), nxt[SCR, "damage"].item()
                print(f"lap {laps}: {lap:.3f} s, top speed {top_speed:.1f} km/h, damage {damage:.0f}")
            if nxt["done"].item() or laps >= args.laps:
                reason = EndReason(nxt[END_REASON].item())
                break
            td = nxt
        best, ticks = nxt[EPISODE, "best_lap_time"].item(), nxt[EPISODE, "ticks"].item()
        print(f"done: {laps} lap(s), best {best:.3f} s, {ticks} ticks, end: {reason.name}")
        return 0 if laps >= args.laps else 1
    finally:
        env.close()


if __name__ == "__main__":
    raise SystemExit(main())
