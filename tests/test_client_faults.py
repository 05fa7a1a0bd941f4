"""The client's fault handling against a stand-in UDP peer (silence, garbage, queues, no server).

Only the client's own fault cases use a stand-in; every test that claims the
environment works drives real TORCS (tests/test_torcs_*.py).
"""

import socket
import time

import pytest

from racer.envs.torcs.client import RaceOver, ScrClient, ServerLost
from racer.envs.torcs.protocol import Command, ProtocolError

from test_protocol import TICK1


@pytest.fixture
def peer():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    yield s
    s.close()


def identified_client(peer, **kw):
    client = ScrClient(peer.getsockname()[1], **kw)
    client._send(client._identify_msg)
    _, addr = peer.recvfrom(4096)
    peer.sendto(b"***identified***\0", addr)
    peer.sendto(TICK1.encode() + b"\0", addr)
    client._next_sensors(time.monotonic() + 1.0)
    return client, addr


def test_silent_server_is_noticed_within_the_bound(peer):
    client, _ = identified_client(peer, server_timeout=0.3)
    t0 = time.monotonic()
    with pytest.raises(ServerLost, match="sent nothing for 0.3 s"):
        client.exchange(Command())
    assert time.monotonic() - t0 < 0.6


def test_vanished_server_is_noticed_at_once():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens: the kernel answers with port-unreachable
    client = ScrClient(port, server_timeout=5.0)
    t0 = time.monotonic()
    with pytest.raises(ServerLost):
        client.exchange(Command())
    assert time.monotonic() - t0 < 1.0


def test_no_server_at_identification_has_a_deadline():
    client = ScrClient(1, server_timeout=0.2)  # port 1: nothing there
    with pytest.raises(ServerLost, match="within 0.3 s"):
        client.identify(deadline=0.3)


def test_queued_messages_are_drained_to_the_newest(peer):
    client, addr = identified_client(peer)
    for i in range(5):
        peer.sendto(TICK1.replace("(curLapTime -0.982)", f"(curLapTime {i})").encode() + b"\0", addr)
    time.sleep(0.05)
    flat = client.exchange(Command())
    assert flat[1] == 4.0  # curLapTime of the newest
    assert client.stale_ticks == 4


def test_garbage_from_the_server_names_the_problem(peer):
    client, addr = identified_client(peer)
    peer.sendto(b"(angle 0.1)(track 1 2 3)\0", addr)
    with pytest.raises(ProtocolError, match="track"):
        client.exchange(Command())


def test_shutdown_ends_the_race(peer):
    client, addr = identified_client(peer)
    peer.sendto(b"***shutdown***\0", addr)
    with pytest.raises(RaceOver):
        client.exchange(Command())
