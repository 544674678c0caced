"""The bus worker shared by the driver, the CiA 402 master and both emulators: its Notifier and its tick thread."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import can
from can_rig import wait_for

from walkassist_ros.can.cia402_emulator import Cia402Emulator
from walkassist_ros.can.worker import BusWorker, CallbackListener


class _Worker(BusWorker):
    """A worker that counts its ticks and keeps the frames it receives."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.ticks = 0
        self.frames: list[can.Message] = []
        self.errors: list[Exception] = []
        self._init_worker()

    def tick(self) -> None:
        self.ticks += 1


def test_frames_reach_the_listener_and_stop_releases_the_network(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A frame on the bus reaches the callback; the network gets the Notifier, and loses it on stop."""
    network = SimpleNamespace(notifier=None)
    w = _Worker(bus_pair[0])
    w._listen([CallbackListener(w.frames.append, w.errors.append)], network)
    assert isinstance(network.notifier, can.Notifier)
    bus_pair[1].send(can.Message(arbitration_id=0x123, data=b'\x01', is_extended_id=False))
    assert wait_for(lambda: len(w.frames) == 1)
    assert w.frames[0].arbitration_id == 0x123
    w.stop()
    assert network.notifier is None and w._notifier is None
    w.stop()  # a second stop does nothing


def test_one_tick_thread_and_a_failing_tick_goes_on(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Starting twice runs one thread; a tick that raises is logged and the next one runs; stop ends the thread."""
    w = _Worker(bus_pair[0])
    calls = []

    def tick() -> None:
        calls.append(threading.current_thread())
        if len(calls) == 1:
            raise RuntimeError('first tick fails')

    w._start_ticking(tick, 0.001, 'test ticker')
    first = w._ticker
    w._start_ticking(tick, 0.001, 'test ticker')
    assert w._ticker is first
    assert wait_for(lambda: len(calls) >= 3)
    assert {t.name for t in calls} == {'test ticker'}
    w.stop()
    assert w._ticker is None and not first.is_alive()


def test_cia402_emulator_ticks_again_after_a_stop(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """The emulator's own thread: started twice it runs once; after stop it can start again (the drives go on)."""
    emu = Cia402Emulator(bus_pair[1], wheels=lambda: ((0.0, 0.0), (0.0, 0.0)))
    try:
        assert emu.start(0.002) is emu
        thread = emu._ticker
        emu.start(0.002)
        assert emu._ticker is thread
        assert wait_for(lambda: all(d.last_now > 0 for d in emu.drives.values()))
        emu.stop()
        assert emu._ticker is None and not thread.is_alive()
        for d in emu.drives.values():
            d.last_now = 0.0
        emu.start(0.002)
        assert wait_for(lambda: all(d.last_now > 0 for d in emu.drives.values()))
    finally:
        emu.stop()
