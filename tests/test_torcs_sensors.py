"""Opponent sectors and focus beams as our server reports them, on real TORCS."""

import math
import threading

import numpy as np
import pytest

from racer.envs import Opponent, RaceConfig
from racer import protocol
from racer.envs.torcs.client import ScrClient
from racer.envs.torcs.instance import TorcsInstance
from racer.protocol import Command

pytestmark = pytest.mark.torcs
EXTRA = ("x", "y", "yaw")


def sector_and_distance(me: dict, other: dict) -> tuple[int, float]:
    """The standard server's rule: 36 sectors of 10 degrees from behind, counter-clockwise seen from above."""
    dx, dy = other["x"] - me["x"], other["y"] - me["y"]
    rel = math.degrees(me["yaw"]) - math.degrees(math.atan2(dy, dx))
    rel = (rel + 180.0) % 360.0 - 180.0
    return int((180.0 + rel) / 10.0), math.hypot(dx, dy)


def parse_with_position(data: bytes) -> tuple[np.ndarray, dict]:
    flat = protocol.parse_sensors(data)
    pos = {}
    for name in EXTRA:
        start = data.index(f"({name} ".encode()) + len(name) + 2
        pos[name] = float(data[start : data.index(b")", start)])
    return flat, pos


def test_opponent_sectors_match_the_cars_positions(port):
    """Grid: scr_server 0 on pole, the built-in robot inferno 1 second, scr_server 1 third.

    The two SCR cars report their own positions (x, y, yaw), so each one's view
    of the other is checked exactly; the robot's grid slot (corkscrew: 7 m back
    and 4 m across per slot, 15 m back per row) fixes where scr_server 1 must see it.
    """
    race = RaceConfig(racers=2, opponents=(Opponent("inferno", 1),), grid=(1, 3))
    seen: dict[int, list] = {0: [], 1: []}

    def drive(index: int) -> None:
        with ScrClient(port + index) as client:
            while client._recv(0.02) != protocol.IDENTIFIED + b"\0":
                client._send(client._identify_msg)
            for _ in range(3):  # the first ticks: everyone still on the grid
                data = client._recv(5.0)
                seen[index].append(parse_with_position(data.rstrip(b"\0")))
                # reply after every message, the last included: in synchronous mode the
                # other car's tick waits for this one
                client._send(protocol.format_command(Command(gear=0)))

    with TorcsInstance(race, port=port, extra_fields=True):
        threads = [threading.Thread(target=drive, args=(i,)) for i in (0, 1)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(20)
    opp = protocol.SENSOR_SLICES["opponents"]
    for tick in range(3):
        (f0, p0), (f1, p1) = seen[0][tick], seen[1][tick]
        for flat, me, other in ((f0, p0, p1), (f1, p1, p0)):
            sector, dist = sector_and_distance(me, other)
            assert flat[opp][sector] == pytest.approx(dist, abs=0.01), (tick, sector, flat[opp])
        # scr_server 1 (third slot) sees inferno (second slot) 8 m ahead, 4 m to its right
        assert f1[opp][20] == pytest.approx(math.hypot(8.0, 4.0), abs=0.1)
        # only the two other cars are in range
        assert np.sum(f0[opp] < 200) == 2 and np.sum(f1[opp] < 200) == 2


def test_focus_beams_once_a_second(port):
    track = protocol.SENSOR_SLICES["track"]
    focus = protocol.SENSOR_SLICES["focus"]
    lap_time = protocol.SENSOR_SLICES["curLapTime"].start
    angle, pos = protocol.SENSOR_SLICES["angle"].start, protocol.SENSOR_SLICES["trackPos"].start
    readings = []
    with TorcsInstance(RaceConfig(), port=port), ScrClient(port) as client:
        flat = client.identify()
        for tick in range(460):
            # keep to the track axis at a moderate speed; focus 360 asks for no reading
            direction = 0.0 if tick < 200 else (45.0 if tick < 400 else 360.0)
            steer = float(np.clip((flat[angle] - 0.5 * flat[pos]) / 0.366, -1, 1))
            flat = client.exchange(Command(accel=0.4, gear=1, steer=steer, focus=direction))
            if direction == 360.0:
                assert np.all(flat[focus] == -1)
            elif flat[focus][0] != -1:
                readings.append((flat[lap_time], direction, flat[track].copy(), flat[focus].copy()))
            assert abs(flat[pos]) < 1
    times = [r[0] for r in readings]
    assert len(readings) >= 6
    assert np.all(np.diff(times) >= 1.0 - 1e-6) and np.all(np.diff(times) < 1.1)
    for _, direction, beams, beam in readings:
        # the middle focus beam looks where the track beam of the same angle looks
        index = protocol.DEFAULT_ANGLES.index(int(direction))
        assert beam[2] == pytest.approx(beams[index], rel=2e-3, abs=0.02)
        assert np.all(beam > 0)
