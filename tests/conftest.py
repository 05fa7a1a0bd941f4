"""Shared fixtures: free UDP ports for real TORCS instances, constant commands, a real PostgreSQL server."""

import os
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from racer.envs.torcs.instance import port_is_free

ROOT = Path(__file__).resolve().parents[1]


def _share(low: int, high: int) -> range:
    """This process's share of the ports ``low`` to ``high - 1``: all of them, or one slice per pytest-xdist
    worker (``gwK`` of ``PYTEST_XDIST_WORKER_COUNT``), so that workers never probe the same port at once."""
    worker, count = os.environ.get("PYTEST_XDIST_WORKER", "gw0"), int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    width = (high - low) // count
    start = low + int(worker.removeprefix("gw")) * width
    return range(start, start + width)


_ports = iter(_share(3101, 4000))


@pytest.fixture
def port():
    """A UDP port on loopback that nothing holds right now (distinct per test; a test may also use the next few)."""
    for p in _ports:
        if port_is_free(p):
            return p
    raise RuntimeError("no free UDP port left in this worker's share of 3101-3999")


def command(accel=0.0, brake=0.0, steer=0.0, gear=1, clutch=0.0, batch=()):
    """A TensorDict holding one SCR command under ("command", ...)."""
    f = lambda v: torch.full(batch + (1,), float(v))  # noqa: E731
    cmd = TensorDict(
        accel=f(accel), brake=f(brake), steer=f(steer), clutch=f(clutch),
        gear=torch.full(batch + (1,), int(gear)), batch_size=batch,
    )  # fmt: skip
    return TensorDict(command=cmd, batch_size=batch)


@pytest.fixture(scope="session")
def postgres_url():
    """A real PostgreSQL database: ``RACER_TEST_POSTGRES_URL`` (``.ci/run`` starts a local server and sets it),
    else a throwaway server started here with ``scripts/postgres.sh`` and stopped after the session."""
    if os.environ.get("RACER_TEST_POSTGRES_URL"):
        yield os.environ["RACER_TEST_POSTGRES_URL"]
        return
    script = str(ROOT / "scripts" / "postgres.sh")
    folder = tempfile.mkdtemp(prefix="racer-pg-")  # under /tmp, reachable by the postgres user when run as root
    pg_port = next(p for p in _share(5490, 5600) if _tcp_free(p))
    out = subprocess.run(["bash", script, "start", folder, str(pg_port)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, f"could not start PostgreSQL: {out.stderr}"
    try:
        yield out.stdout.strip().splitlines()[-1]
    finally:
        subprocess.run(["bash", script, "stop", folder], timeout=60)
        shutil.rmtree(folder, ignore_errors=True)


def _tcp_free(p: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", p)) != 0
