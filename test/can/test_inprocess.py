"""The in-process bus of interface virtual: the virtual bus's frames, cheap copies, skip sets, synchronous channels."""

from __future__ import annotations

import copy
import threading
from collections.abc import Iterator

import can
import pytest
from can_rig import wait_for

from walkassist_ros.can.bus import open_bus
from walkassist_ros.can.error_frames import error_frame
from walkassist_ros.can.inprocess import InProcessBus, is_synchronous, set_synchronous
from walkassist_ros.can.worker import BusWorker, CallbackListener


@pytest.fixture
def trio(channel: str) -> Iterator[tuple[InProcessBus, InProcessBus, can.BusABC]]:
    """Two in-process buses (as open_bus gives them) and a plain python-can virtual bus on one channel."""
    a = open_bus('virtual', channel)
    b = open_bus('virtual', channel)
    plain = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    assert isinstance(a, InProcessBus) and isinstance(b, InProcessBus)
    yield a, b, plain
    for bus in (a, b, plain):
        bus.shutdown()
    set_synchronous(channel, False)


def _frame(i: int = 0x140, data: bytes = b'\x01\x02\x03') -> can.Message:
    return can.Message(arbitration_id=i, data=data, is_extended_id=False)


def test_a_frame_arrives_as_the_virtual_bus_delivers_it(trio: tuple[InProcessBus, InProcessBus, can.BusABC]) -> None:
    """Every field of the received frame is what python-can's own virtual bus (a deepcopy) gives."""
    a, b, plain = trio
    sent = can.Message(arbitration_id=0x1ABCDE, data=b'\x10\x20', is_extended_id=True, dlc=2)
    a.send(sent)
    got_b, got_plain = b.recv(1.0), plain.recv(1.0)
    assert got_b is not None and got_plain is not None
    want = copy.deepcopy(sent)
    want.timestamp, want.channel, want.is_rx = got_b.timestamp, a.channel_id, True
    assert got_b.equals(want, timestamp_delta=None, check_channel=True, check_direction=True)
    assert got_plain.equals(got_b, timestamp_delta=0.0, check_channel=True, check_direction=True)
    assert a.recv(0.01) is None  # not its own frames
    got_b.data[0] = 0xFF  # each receiver has its own payload
    assert got_plain.data[0] == 0x10 and sent.data[0] == 0x10
    plain.send(_frame(0x7))
    got = a.recv(1.0)
    assert got is not None and got.arbitration_id == 0x7


def test_skipped_frames_do_not_reach_the_queue(trio: tuple[InProcessBus, InProcessBus, can.BusABC]) -> None:
    """A skipped id from an in-process sender is put in no queue of the skipping bus; error frames always are."""
    a, b, plain = trio
    b.skip([(0x140, False)])
    assert b.skipped == frozenset({(0x140, False)})
    a.send(_frame(0x140))
    a.send(can.Message(arbitration_id=0x140, data=b'', is_extended_id=True))  # the extended id is another frame
    a.send(error_frame(bus_off=True))
    a.send(_frame(0x141))
    got = [b.recv(1.0) for _ in range(3)]
    assert [(m.arbitration_id, m.is_extended_id, m.is_error_frame) for m in got if m is not None] == [
        (0x140, True, False), (error_frame(bus_off=True).arbitration_id, False, True), (0x141, False, False)]
    assert b.recv(0.01) is None
    assert plain.recv(1.0) is not None  # the plain bus skips nothing
    plain.send(_frame(0x140))  # the queue refuses it from a plain sender too
    plain.send(_frame(0x142))
    got_plain = b.recv(1.0)
    assert got_plain is not None and got_plain.arbitration_id == 0x142


class _Worker(BusWorker):
    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.frames: list[tuple[int, str]] = []
        self._init_worker()

    def on_frame(self, msg: can.Message) -> None:
        self.frames.append((msg.arbitration_id, threading.current_thread().name))


def test_a_synchronous_channel_delivers_in_the_sender_s_thread(
        trio: tuple[InProcessBus, InProcessBus, can.BusABC]) -> None:
    """On a synchronous channel a worker has an in-process frame before send returns; a plain bus's via its queue."""
    a, b, plain = trio
    assert not a.synchronous
    set_synchronous(a.channel_id)
    assert a.synchronous and is_synchronous(b.channel_id)
    w = _Worker(b)
    w._listen([CallbackListener(w.on_frame, lambda exc: None)])
    try:
        a.send(_frame(0x120))
        assert w.frames == [(0x120, threading.current_thread().name)]
        plain.send(_frame(0x121))
        assert wait_for(lambda: len(w.frames) == 2)
        assert w.frames[1][0] == 0x121 and w.frames[1][1] != threading.current_thread().name
    finally:
        w.stop()
    a.send(_frame(0x122))  # stopped: no handler any more, the frame waits in the queue
    assert len(w.frames) == 2
    got = b.recv(1.0)
    assert got is not None and got.arbitration_id == 0x122


def test_a_failing_handler_does_not_fail_the_send(trio: tuple[InProcessBus, InProcessBus, can.BusABC]) -> None:
    """What a receiver's handler raises is logged; the sender and the other receivers go on."""
    a, b, plain = trio
    set_synchronous(a.channel_id)

    def boom(msg: can.Message) -> None:
        raise RuntimeError('boom')

    b.deliver_to(boom)
    a.send(_frame(0x130))
    got = plain.recv(1.0)
    assert got is not None and got.arbitration_id == 0x130


def test_the_last_bus_on_a_channel_forgets_it_is_synchronous(channel: str) -> None:
    """Shutting the channel's last in-process bus down clears its synchronous mark."""
    set_synchronous(channel)
    bus = open_bus('virtual', channel)
    other = open_bus('virtual', channel)
    bus.shutdown()
    assert is_synchronous(channel)
    other.shutdown()
    assert not is_synchronous(channel)
