"""Fixtures of the CAN tests: a virtual channel per test, the protocol, a settable clock, waiting."""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator

import can
import pytest
from can_rig import FakeClock

from walkassist_ros.can.protocol import Protocol

_seq = itertools.count()


@pytest.fixture(scope='session')
def protocol() -> Protocol:
    """The shipped DBC and default layout."""
    return Protocol.load()


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A virtual-bus channel name of this test alone."""
    return f'{request.node.nodeid}-{os.getpid()}-{next(_seq)}'


@pytest.fixture
def bus_pair(channel: str) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two virtual buses on the test's channel: (controller side, device side)."""
    a = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    b = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    yield a, b
    a.shutdown()
    b.shutdown()


@pytest.fixture
def clock() -> FakeClock:
    """A clock set by hand."""
    return FakeClock()
