"""Faults on real TORCS: a killed instance, a stalled client, garbage datagrams, a busy port."""

import os
import signal
import socket
import time

import pytest

from racer.envs import LEAGUE_TIMEOUT_US, EndReason, RaceConfig, TorcsEnv, TorcsEnvConfig
from racer import protocol
from racer.envs.torcs.instance import PortBusy, TorcsCrashed
from racer.envs.torcs_lane import TorcsLane

from conftest import command

pytestmark = pytest.mark.torcs


def drive(env, td, n, **cmd):
    for _ in range(n):
        td = env.step(td.update(command(**cmd)))["next"]
    return td


def test_killed_torcs_raises_a_clear_error(port):
    env = TorcsEnv(port=port)
    try:
        td = drive(env, env.reset(), 60, accel=0.5)
        os.killpg(env.instance.pid, signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(TorcsCrashed, match="on_crash='restart'"):
            drive(env, td, 5, accel=0.5)
        assert time.monotonic() - t0 < env.config.server_timeout + 1.0
    finally:
        env.close()


def test_killed_torcs_recovers_when_configured(port):
    env = TorcsEnv(port=port, on_crash="restart")
    try:
        first = env.reset()
        td = drive(env, first.clone(), 60, accel=0.5)
        os.killpg(env.instance.pid, signal.SIGKILL)
        td = env.step(td.update(command(accel=0.5)))["next"]
        assert td["end_reason"].item() == EndReason.SERVER_LOST and td["terminated"].item()
        again = env.reset()
        assert env.instance.starts == 2 and env.instance.running
        assert again["scr", "curLapTime"].item() == first["scr", "curLapTime"].item()
        drive(env, again, 20, accel=0.5)
    finally:
        env.close()


def test_stalled_client_is_drained_without_lasting_lag(port):
    env = TorcsEnv(port=port, timeout_us=LEAGUE_TIMEOUT_US)
    try:
        td = drive(env, env.reset(), 80, accel=0.3)
        before = td["scr", "curLapTime"].item()
        time.sleep(1.0)  # the learner stalls; the server simulates on with the old command
        td = env.step(td.update(command(accel=0.3)))["next"]
        stale = td["stale_ticks"].item()
        jumped = td["scr", "curLapTime"].item() - before
        assert stale >= 40, f"only {stale} stale ticks in a 1 s stall"
        assert jumped == pytest.approx(0.02 * (stale + 1), abs=0.1)
        # afterwards every exchange returns the newest message: the simulated time each
        # step advances is one tick plus the stale ticks it counted (on this shared machine
        # an OS hiccup over 10 ms costs a tick now and then; it is counted, not lagged behind)
        for _ in range(20):
            before = td["scr", "curLapTime"].item()
            td = env.step(td.update(command(accel=0.3)))["next"]
            ticks = 1 + td["stale_ticks"].item()
            per_tick = (td["scr", "curLapTime"].item() - before) / ticks
            assert 0.0195 <= per_tick <= 0.0225, (ticks, per_tick)  # 20 ms ticks, 22 ms for some in the first lap
    finally:
        env.close()


def test_garbage_and_oversized_datagrams_do_not_crash_torcs(port):
    env = TorcsEnv(port=port)
    try:
        td = drive(env, env.reset(), 30, accel=0.5)
        # stand in for the client's reply: garbage, then a datagram far beyond any buffer
        env.client._send(b"\xff\x00(accel (steer nan)(gear 99)" + b"x" * 100)
        env.client._next_sensors(time.monotonic() + 2.0)
        env.client._send(b"(accel 1)" * 7000)
        env.client._next_sensors(time.monotonic() + 2.0)
        td = drive(env, td, 30, accel=0.5)
        assert env.instance.running
        assert td["scr", "distRaced"].item() > 0
    finally:
        env.close()


def test_missing_command_fields_take_the_defaults(port):
    env = TorcsEnv(port=port)
    try:
        td = drive(env, env.reset(), 150, accel=1.0, gear=2)
        assert td["scr", "gear"].item() == 2
        for _ in range(5):  # a command without a gear field: the server drives gear 1
            env.client._send(b"(accel 0.5)(steer 0)")
            flat = env.client._next_sensors(time.monotonic() + 2.0)
        assert flat[protocol.SENSOR_SLICES["gear"]][0] == 1
    finally:
        env.close()


@pytest.mark.parametrize("racers, held", [(1, 0), (2, 1)])
def test_busy_port_is_a_clear_error_before_torcs_starts(port, racers, held):
    """The port of racer's first car, or of its second (port + 1), held by another socket."""
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", port + held))
    env = TorcsEnv(TorcsEnvConfig(race=RaceConfig(racers=racers), port=port))
    try:
        with pytest.raises(PortBusy, match=f"UDP port {port + held} .*already in use.*env.port=P in racer.train"):
            env.reset()
        assert not env.instance.running
    finally:
        env.close()
        holder.close()


def test_a_torcs_that_exits_before_identifying_is_reported_at_once(port):
    lane = TorcsLane(TorcsEnvConfig(port=port), port)
    try:
        lane.open_client()
        lane.instance.start()
        os.killpg(lane.instance.pid, signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(TorcsCrashed, match="exited"):
            lane.identify()
        assert time.monotonic() - t0 < 2.0  # not the 10 s identification deadline
    finally:
        lane.close()


@pytest.mark.parametrize("bad", [70000, -1, 80, 65535])
def test_a_port_out_of_range_names_the_range_and_the_setting(bad):
    racers = 2 if bad == 65535 else 1  # the second car would need 65536
    with pytest.raises(ValueError, match=f"port {bad} is out of range.*from 1024 to {65536 - racers}.*env.port=P"):
        TorcsEnv(TorcsEnvConfig(race=RaceConfig(racers=racers), port=bad))
