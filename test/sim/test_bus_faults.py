"""Which devices' frames a bus fault of the simulated walker hits (sim/bus_faults.py)."""

from __future__ import annotations

import can
import pytest

from walkassist_ros.can.emulator import EmulatorFaults
from walkassist_ros.can.protocol import DEVICES, DRIVES, FORCE, SLOPE, Protocol
from walkassist_ros.sim.bus_faults import SendTap, can_fault_now, compose_faults, feedback_intact
from walkassist_ros.sim.devices import STREAMS
from walkassist_ros.sim.faults import Window


@pytest.fixture(scope='module')
def protocol() -> Protocol:
    """The package's DBC."""
    return Protocol.load()


def test_a_bus_fault_acts_in_its_window_on_its_devices() -> None:
    """``drives`` names both drives, ``all`` every device; outside the window or without a kind: none."""
    window = Window(1.0, 2.0)
    assert can_fault_now('silent', 'drives', window, 1.5) == ('silent', DRIVES)
    assert can_fault_now('bad_checksum', 'all', window, 2.9) == ('bad_checksum', DEVICES)
    assert can_fault_now('wrong_dlc', FORCE, window, 1.0) == ('wrong_dlc', (FORCE,))
    assert can_fault_now('silent', 'drives', window, 3.5) is None
    assert can_fault_now('', 'drives', window, 1.5) is None


def test_a_stream_not_emitted_silences_its_device_and_the_injected_faults_stay(protocol: Protocol) -> None:
    """A dropped imu sample silences the slope sensor; hand-injected faults are copied, never changed."""
    injected = EmulatorFaults(counter_jump={FORCE})
    out = compose_faults(injected, [s for s in STREAMS if s != 'imu'], None, protocol)
    assert out.silent == {SLOPE} and out.counter_jump == {FORCE}
    assert injected.silent == set()
    assert feedback_intact(out, protocol)


def test_bus_off_silences_every_device_and_a_drive_fault_breaks_the_feedback(protocol: Protocol) -> None:
    """bus_off: every device silent; fault bits on a drive: its feedback is no longer intact."""
    out = compose_faults(EmulatorFaults(), STREAMS, ('bus_off', DEVICES), protocol)
    assert out.silent == set(DEVICES) and not feedback_intact(out, protocol)
    bits = compose_faults(EmulatorFaults(), STREAMS, ('fault_bits', DRIVES[:1]), protocol)
    assert bits.fault_bits.get(DRIVES[0]) and not feedback_intact(bits, protocol)


def test_the_send_tap_notes_the_ids_it_sends() -> None:
    """Every frame sent through the tap reaches the bus and its id is noted."""
    sent: set[int] = set()
    with can.Bus(interface='virtual', channel='h_sendtap', receive_own_messages=True) as bus:
        tap = SendTap(bus, sent)
        tap.send(can.Message(arbitration_id=0x123, data=b'\x01', is_extended_id=False))
        got = bus.recv(1.0)
        assert got is not None and got.arbitration_id == 0x123
        assert sent == {0x123} and tap.channel_info == bus.channel_info
