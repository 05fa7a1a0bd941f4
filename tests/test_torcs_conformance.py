"""Conformance: our scr_server replays the golden open-loop run of a standard server (real TORCS)."""

import json
import re
import time
from pathlib import Path

import pytest

from racer.envs.torcs.client import ScrClient
from racer.envs.torcs.instance import TorcsInstance
from racer.protocol import RESTART
from racer.envs.torcs.race_file import RaceConfig

pytestmark = pytest.mark.torcs
DATA = Path(__file__).parent / "data"
GOLDEN = json.loads((DATA / "golden-openloop.json").read_text())
FIELD = re.compile(r"\(([A-Za-z]+)((?: [^ ()]+)+)\)")


def command_for(tick: int) -> bytes:
    cmds = GOLDEN["commands"]
    if tick <= 150:
        return cmds["ticks 1-150"].encode()
    if tick < 300:
        return cmds["ticks 151-299"].encode()
    return cmds["tick 300"].encode()


def fields(text: str) -> dict[str, list[str]]:
    return {m.group(1): m.group(2).split() for m in FIELD.finditer(text)}


#: Fields whose values racer's robot computes by its own ray walk (rays.cpp), not the standard server's formulas:
#: they agree to the 6th significant digit (at most 1e-5 relative on these ticks), not byte for byte.
RANGE_FINDERS = ("track", "focus")


def assert_conforms(tick: int, got: str, want: str) -> None:
    g, w = fields(got), fields(want)
    assert list(g) == list(w), f"tick {tick}: fields {list(g)} != {list(w)}"
    for name, wv in w.items():
        gv = g[name]
        assert len(gv) == len(wv), f"tick {tick} {name}: {len(gv)} values, want {len(wv)}"
        for i, (a, b) in enumerate(zip(gv, wv)):
            if name in RANGE_FINDERS:
                tol = 2e-5 * abs(float(b))
                assert abs(float(a) - float(b)) <= tol, f"tick {tick} {name}[{i}]: {a} vs {b} (tolerance {tol:g})"
            else:
                assert a == b, f"tick {tick} {name}[{i}]: {a} != {b} (the standard server's bytes)"


def test_golden_openloop_replay(port):
    # the race of tests/data/race.xml, listed twice: after the restart TORCS waits at the next grid
    # (with one race it exits then, and `inst.running` would race against that exit)
    race = RaceConfig(track="corkscrew", category="road", car="car1-ow1", laps=1, races=2,
                      fuel_factor=1.0, damage_factor=1.0)  # fmt: skip
    with TorcsInstance(race, port=port) as inst, ScrClient(port) as client:
        for _ in range(500):  # TORCS binds the port a few tens of ms after it starts
            client._send(GOLDEN["init"].encode())
            reply = client._recv(0.02)
            if reply:
                break
            time.sleep(0.02)
        assert reply == b"***identified***\0"
        got = {}
        for tick in range(1, 301):
            data = client._recv(5.0)
            assert data is not None and data.endswith(b"\0"), f"tick {tick}: no NUL-terminated message"
            got[tick] = data.rstrip(b"\0").decode()
            client._send(command_for(tick))
        after = client._recv(5.0)
        assert after.rstrip(b"\0") == RESTART
        assert inst.running
    compared = 0
    for key, want in GOLDEN["messages"].items():
        if key.startswith("tick_"):
            assert_conforms(int(key[5:]), got[int(key[5:])], want)
            compared += 1
    assert compared == 5
    assert GOLDEN["messages"]["after_tick_300"] == RESTART.decode()


def test_gears_pass_on_as_the_standard_server_passes_them(port):
    """The standard server reads the gear as an integer (2.6 is 2) and hands it on; the physics ignores a gear
    the car lacks (-50, 9 on car1-ow1's seven), where racer's robot once rounded and clamped it."""
    with TorcsInstance(RaceConfig(laps=1), port=port), ScrClient(port) as client:
        client.identify()
        engaged = {}
        for sent, ticks in (("1", 100), ("-50", 40), ("2.6", 40), ("9", 40)):
            for _ in range(ticks):
                client._send(f"(accel 0.5)(brake 0)(gear {sent})(steer 0)(clutch 0)".encode())
                data = client._recv(5.0)
                assert data is not None
            engaged[sent] = fields(data.rstrip(b"\0").decode())["gear"][0]
    assert engaged == {"1": "1", "-50": "1", "2.6": "2", "9": "2"}
