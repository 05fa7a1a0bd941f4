"""No stranger drives the car: racer's robot obeys only the client that identified (real TORCS)."""

import random
import socket
import threading
import time
from contextlib import contextmanager

import pytest
from conftest import command

from racer.envs import RaceConfig, TorcsEnv
from racer import protocol
from racer.envs.torcs.client import ScrClient
from racer.envs.torcs.instance import TorcsInstance
from racer.envs.torcs_lane import TorcsLane
from racer.laps import drive, lane_steps
from racer.teacher import Teacher, TeacherParams
from racer.tuning.objective import TrialConditions, run_trial, teacher_commands

pytestmark = pytest.mark.torcs

TUNED = "conf/teacher/hillclimb.json"
INIT = protocol.format_identify()


def test_a_strangers_datagrams_change_nothing(port):
    """(meta 1), (gear -50), full brake, a new identification and 200 random datagrams, each sent by another
    socket just before the client's reply: the tuned teacher's lap, its top speed and stale_ticks are those of
    an undisturbed lap, and the robot counts what it ignored."""
    params = TeacherParams.load(TUNED)
    cond = TrialConditions(race=RaceConfig(laps=1), score="first")
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = random.Random(0)
    attacks = {100: b"(meta 1)", 200: b"(gear -50)", 300: b"(accel 0)(brake 1)(steer 1)", 400: INIT}
    attacks.update({t: rng.randbytes(rng.randint(1, 300)) for t in range(500, 700)})
    ticks, sent = [0], []

    def attack(step):  # after tick N is received, before the client's reply to it
        ticks[0] += 1
        if ticks[0] in attacks:
            stranger.sendto(attacks[ticks[0]], ("127.0.0.1", port))
            sent.append(ticks[0])

    undisturbed = run_trial(params, port + 1, cond)  # this machine's lap (it differs by ms between machines)
    lane = TorcsLane(cond.env_config(port), port)
    try:
        act = teacher_commands(Teacher(params), params.aids(), lane)
        result = drive(lane_steps(lane, act), laps=1, on_tick=attack)
        assert len(sent) == len(attacks)
        assert result.laps == undisturbed.laps and result.stale_ticks == 0 and result.end_reason.name == "NONE"
        time.sleep(1.1)  # the robot logs its count at most a second late: one more makes it log now
        stranger.sendto(b"(accel 1)", ("127.0.0.1", port))
        deadline = time.monotonic() + 5
        while lane.instance.ignored_datagrams() < len(attacks) + 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lane.instance.ignored_datagrams() == len(attacks) + 1
        stranger.settimeout(0.2)
        with pytest.raises(TimeoutError):
            stranger.recv(4096)  # nothing was ever sent to the stranger
    finally:
        lane.close()
        stranger.close()


@contextmanager
def stranger_spamming(port: int):
    """A stranger's socket sending identifications to ``port`` from a thread while the block runs; yields the
    list of what the server answered it (it should stay empty)."""
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.settimeout(0.01)
    heard: list[bytes] = []
    stop = threading.Event()

    def spam():
        while not stop.is_set():
            stranger.sendto(INIT, ("127.0.0.1", port))
            try:
                heard.append(stranger.recv(4096))
            except (TimeoutError, ConnectionRefusedError):
                pass

    spammer = threading.Thread(target=spam, daemon=True)
    spammer.start()
    try:
        yield heard
    finally:
        stop.set()
        spammer.join()
        stranger.close()


def test_a_stranger_cannot_take_over_at_a_restart(port):
    """A stranger spamming identifications while the client restarts the race: the client gets its new race,
    the stranger gets nothing."""
    lane = TorcsLane(TrialConditions(race=RaceConfig(laps=1)).env_config(port), port)
    try:
        lane.start_episode()
        for _ in range(50):
            lane.send(protocol.Command(accel=0.5))
            lane.receive()
        with stranger_spamming(port) as heard:
            time.sleep(0.2)
            first = lane.start_episode()  # restart: the next race of the file waits for an identification
            assert first[protocol.SENSOR_SLICES["distRaced"]][0] < 1.0  # at the grid
            lane.send(protocol.Command(accel=0.5))
            assert lane.receive().reason.name == "NONE"
        assert heard == [] and lane.instance.ignored_datagrams() > 0
    finally:
        lane.close()


def test_the_ignored_count_is_the_sum_over_races(port):
    """Each race of one TORCS process loads the robot afresh and its count starts again: 2, 4 and 8 strangers'
    datagrams in three races count 14 (powers of two, which the robot logs at once)."""
    env = TorcsEnv(port=port)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for count in (2, 4, 8):
            td = env.reset()
            for tick in range(40):
                if tick == 10:
                    for _ in range(count):
                        stranger.sendto(b"(accel 1)", ("127.0.0.1", port))
                td = env.step(td.update(command(accel=0.3)))["next"]
        deadline = time.monotonic() + 5
        while env.ignored_datagrams < 14 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert env.instance.starts == 1 and env.ignored_datagrams == 14
    finally:
        env.close()
        stranger.close()


def test_an_unpinned_client_keeps_its_guard_into_the_next_race(port):
    """No client pinned (as with pytocl): a stranger spamming identifications through a restart does not take
    the next race of the same TORCS process; the client that drove the last one does."""
    with TorcsInstance(RaceConfig(laps=1, races=3), port=port) as instance, ScrClient(port) as client:
        client.identify()
        for _ in range(50):
            client.exchange(protocol.Command(accel=0.5))
        with stranger_spamming(port) as heard:
            time.sleep(0.2)
            first = client.restart()  # the next race of the process: a new robot module, a new socket
            assert first[protocol.SENSOR_SLICES["distRaced"]][0] < 1.0
            client.exchange(protocol.Command(accel=0.5))
        assert instance.starts == 1 and heard == []
