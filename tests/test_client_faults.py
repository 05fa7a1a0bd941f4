"""The client's fault handling against a stand-in UDP peer (silence, garbage, queues, no server).

Only the client's own fault cases use a stand-in; every test that claims the
environment works drives real TORCS (tests/test_torcs_*.py).
"""

import socket
import threading
import time

import pytest

from racer.envs.torcs.client import RaceOver, ScrClient, ServerLost
from racer.protocol import Command, ProtocolError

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


def message(lap_time: float) -> bytes:
    return TICK1.replace("(curLapTime -0.982)", f"(curLapTime {lap_time})").encode() + b"\0"


def answer_next_command(peer, addr, replies):
    """Stand in for the server's next tick: wait for the command, then send ``replies``."""

    def run():
        peer.recvfrom(4096)
        for r in replies:
            peer.sendto(r, addr)

    t = threading.Thread(target=run)
    t.start()
    return t


def test_messages_queued_during_a_stall_are_dropped_as_stale(peer):
    client, addr = identified_client(peer)
    for i in range(5):  # the server simulated 5 ticks on while the client stalled
        peer.sendto(message(i), addr)
    time.sleep(0.05)
    t = answer_next_command(peer, addr, [message(9)])
    flat = client.exchange(Command())
    t.join()
    assert flat[1] == 9.0  # the message sent after our command, not a queued one
    assert client.stale_ticks == 5


def test_garbage_from_the_server_names_the_problem(peer):
    client, addr = identified_client(peer)
    t = answer_next_command(peer, addr, [b"(angle 0.1)(track 1 2 3)\0"])
    with pytest.raises(ProtocolError, match="track"):
        client.exchange(Command())
    t.join()


def test_shutdown_ends_the_race(peer):
    client, addr = identified_client(peer)
    peer.sendto(b"***shutdown***\0", addr)
    with pytest.raises(RaceOver):
        client.exchange(Command())
