"""Shared fixtures: free UDP ports for real TORCS instances, constant commands."""

import itertools

import pytest
import torch
from tensordict import TensorDict

from racer.envs.torcs.instance import port_is_free

_ports = itertools.count(3101)


@pytest.fixture
def port():
    """A UDP port on loopback that nothing holds right now (distinct per test)."""
    for p in _ports:
        if port_is_free(p) and p < 4000:
            return p
    raise RuntimeError("no free UDP port in 3101-3999")


def command(accel=0.0, brake=0.0, steer=0.0, gear=1, clutch=0.0, batch=()):
    """A TensorDict holding one SCR command under ("command", ...)."""
    f = lambda v: torch.full(batch + (1,), float(v))  # noqa: E731
    cmd = TensorDict(
        accel=f(accel), brake=f(brake), steer=f(steer), clutch=f(clutch),
        gear=torch.full(batch + (1,), int(gear)), batch_size=batch,
    )  # fmt: skip
    return TensorDict(command=cmd, batch_size=batch)
