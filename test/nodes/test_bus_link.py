"""The bus link under both drive protocols: one mechanism (open, reopen, faults, wake-ups, close) for DBC, CiA 402."""

from __future__ import annotations

import dataclasses
import itertools
import os
from collections.abc import Callable, Iterator

import can
import pytest

from walkassist_ros.can.bus import BusParams
from walkassist_ros.can.driver import BUS, Fault, Level, WheelReading
from walkassist_ros.can.errors import CanLayerInitializationError
from walkassist_ros.can.protocol import DRIVE_LEFT, DRIVE_RIGHT, DRIVES
from walkassist_ros.nodes.bus_link import BusLink, BusReader, DriveBackend, LatestReadings, OnUpdate
from walkassist_ros.nodes.bus_params import bus_param_specs, can_settings
from walkassist_ros.nodes.can_sources import CanForceSource, CanImuSource, CanLink, CanWheelDrive
from walkassist_ros.nodes.cia402_drive import Cia402Link, Cia402WheelDrive, cia402_config

_seq = itertools.count()
#: What the base does and no protocol's link or drive may define again.
LINK_MECHANISM = ('try_open', '_queue', '_kick', '_updated', 'drain', 'healthy', 'close', 'is_open')
DRIVE_MECHANISM = ('read', 'command', 'close')


@dataclasses.dataclass(frozen=True)
class _FlakyParams(BusParams):
    """A virtual bus that cannot be opened while ``down[0]`` holds; ``opened`` keeps what it opened."""

    down: list[bool] = dataclasses.field(default_factory=lambda: [True])
    opened: list[can.BusABC] = dataclasses.field(default_factory=list)

    def open(self) -> can.BusABC:
        """Open the bus, or fail as a missing can0 does."""
        if self.down[0]:
            msg = f'cannot open CAN bus {self.interface}:{self.channel}'
            raise CanLayerInitializationError(msg)
        bus = super().open()
        self.opened.append(bus)
        return bus


def _dbc(params: BusParams, bus: can.BusABC | None = None, on_update: OnUpdate | None = None) -> CanLink:
    values = {s.name: s.default for s in bus_param_specs('virtual', params.channel)}
    settings = dataclasses.replace(can_settings(values, DRIVES), bus=params, reopen_period=0.0)
    return CanLink(settings, bus=bus, clock=lambda: 7.0, on_update=on_update)


def _cia402(params: BusParams, bus: can.BusABC | None = None, on_update: OnUpdate | None = None) -> Cia402Link:
    return Cia402Link(params, cia402_config({}, rpdo_deadline=0.1), bus=bus, clock=lambda: 7.0, reopen_period=0.0,
                      on_update=on_update)


LINKS: dict[str, Callable[..., BusLink]] = {'dbc': _dbc, 'cia402': _cia402}


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A virtual channel of this test alone."""
    return f'{request.node.name}-{os.getpid()}-{next(_seq)}'


@pytest.fixture(params=sorted(LINKS))
def make_link(request: pytest.FixtureRequest) -> Iterator[Callable[..., BusLink]]:
    """Build the protocol's link (closed after the test)."""
    made: list[BusLink] = []

    def make(*args: object, **kwargs: object) -> BusLink:
        link = LINKS[request.param](*args, **kwargs)
        made.append(link)
        return link

    yield make
    for link in made:
        link.close()


def _open_faults(faults: list[Fault]) -> list[Fault]:
    return [f for f in faults if f.source == BUS and f.kind == 'open']


@pytest.mark.parametrize(('protocol_class', 'names'), [
    (CanLink, LINK_MECHANISM), (Cia402Link, LINK_MECHANISM),
    (CanWheelDrive, DRIVE_MECHANISM), (Cia402WheelDrive, DRIVE_MECHANISM),
    (CanForceSource, ('close',)), (CanImuSource, ('close',)),
])
def test_each_protocol_uses_the_one_base(protocol_class: type, names: tuple[str, ...]) -> None:
    """The DBC and CiA 402 sides derive from the bus-link bases and define none of their mechanism again."""
    assert issubclass(protocol_class, (BusLink, BusReader))
    again = [n for n in names for c in protocol_class.__mro__
             if c not in (BusLink, BusReader, DriveBackend, object) and n in vars(c)]
    assert not again, f'{protocol_class.__name__} defines {again} again'


def test_a_bus_that_cannot_be_opened_is_reported_once_retried_and_cleared(
        make_link: Callable[..., BusLink], channel: str) -> None:
    """bus/open ERROR once while the bus stays down (each retry wakes nobody new), OK once it opens."""
    params = _FlakyParams('virtual', channel)
    link = make_link(params)
    wakes: list[int] = []
    link.wake = lambda: wakes.append(1)
    assert not link.is_open and link.driver is None and not link.healthy()
    (down,) = _open_faults(link.drain())
    assert (down.level, down.active, down.time) == (Level.ERROR, True, 7.0)
    assert f'cannot open CAN bus virtual:{channel}' in down.message and 'retrying every' in down.message
    assert not link.try_open() and _open_faults(link.drain()) == [] and wakes == []
    params.down[0] = False
    assert link.try_open() and link.is_open and link.driver is not None
    (up,) = _open_faults(link.drain())
    assert (up.level, up.active, up.message) == (Level.OK, False, f'recovered: bus virtual:{channel} open')
    assert wakes == [1]
    link.close()
    assert not link.is_open and not link.try_open()
    with pytest.raises(can.CanOperationError, match='closed bus'):
        params.opened[0].send(can.Message(arbitration_id=0x7F, data=b'\x00', is_extended_id=False))


def test_a_bus_handed_in_is_used_and_stays_the_callers(make_link: Callable[..., BusLink], channel: str) -> None:
    """With a bus handed in the link opens nothing of its own and leaves that bus open at close."""
    bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    try:
        params = _FlakyParams('virtual', channel)
        link = make_link(params, bus)
        assert link.is_open and params.opened == [] and _open_faults(link.drain()) == []
        link.close()
        assert link.driver is None
        bus.send(can.Message(arbitration_id=0x7F, data=b'\x00', is_extended_id=False))
    finally:
        bus.shutdown()


def test_a_valid_reading_wakes_the_node_and_an_invalid_one_does_not(
        make_link: Callable[..., BusLink], channel: str) -> None:
    """Every reading reaches on_update; only a valid one wakes the node."""
    seen: list[bool] = []
    link = make_link(_FlakyParams('virtual', channel), on_update=lambda _device, reading: seen.append(reading.valid))
    wakes: list[int] = []
    link.wake = lambda: wakes.append(1)
    link._updated(DRIVE_RIGHT, _reading(valid=False))
    assert (seen, wakes) == ([False], [])
    link._updated(DRIVE_RIGHT, _reading(valid=True))
    assert (seen, wakes) == ([False, True], [1])


def _reading(valid: bool, stamp: float = 1.0) -> WheelReading:
    return WheelReading(0.5, 2.0, 100, stamp, valid, '' if valid else 'counter')


def test_the_latest_readings_pair_up_and_an_invalid_one_discards() -> None:
    """take() gives all devices' newest valid readings at once, consumed; an invalid reading drops the pending one."""
    latest = LatestReadings()
    latest.put(DRIVE_RIGHT, _reading(True, 1.0))
    assert latest.take(DRIVE_RIGHT, DRIVE_LEFT) is None
    latest.put(DRIVE_RIGHT, _reading(True, 2.0))
    latest.put(DRIVE_LEFT, _reading(True, 3.0))
    got = latest.take(DRIVE_RIGHT, DRIVE_LEFT)
    assert got is not None and [r.stamp for r in got] == [2.0, 3.0]
    assert latest.take(DRIVE_RIGHT, DRIVE_LEFT) is None
    latest.put(DRIVE_RIGHT, _reading(True, 4.0))
    latest.put(DRIVE_LEFT, _reading(True, 4.0))
    latest.put(DRIVE_LEFT, _reading(False, 5.0))
    assert latest.take(DRIVE_RIGHT, DRIVE_LEFT) is None
    assert latest.take(DRIVE_RIGHT) is not None
