"""The emulated CiA 402 drives on their own: NMT, SDO, RPDO checks and the reaction to a silent master."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator

import can
import canopen
import pytest
from can_rig import wait_for

from walkassist_ros.can.cia402_emulator import Cia402Emulator
from walkassist_ros.can.cia402_profile import State, default_eds
from walkassist_ros.can.emulated_drive import EMCY_HEARTBEAT


@pytest.fixture
def rig(bus_pair: tuple[can.BusABC, can.BusABC]) -> Iterator[tuple[Cia402Emulator, canopen.RemoteNode, can.BusABC]]:
    """The emulator on the device side; a bare canopen node for drive 1 on the controller side."""
    emu = Cia402Emulator(bus_pair[1], wheels=lambda: ((0.0, 0.0), (0.0, 0.0)))
    net = canopen.Network(bus_pair[0])
    net.notifier = can.Notifier(bus_pair[0], net.listeners, 0.02)
    node = net.add_node(1, str(default_eds()))
    try:
        yield emu, node, bus_pair[0]
    finally:
        net.notifier.stop(1.0)
        emu.stop()


def test_reset_node_restores_the_defaults_and_sends_boot_up(rig: tuple) -> None:
    """NMT reset node: settings back to the EDS, a boot-up message, pre-operational."""
    emu, node, bus = rig
    boot: list[bytes] = []
    node.network.subscribe(0x701, lambda _id, data, _t: boot.append(bytes(data)))
    node.sdo[0x6007].raw = 3
    node.nmt.send_command(0x01)
    assert wait_for(lambda: emu.drive('drive_right').nmt == 0x05)
    assert emu.drive('drive_right')._raw(0x6007) == 3
    node.nmt.send_command(0x81)
    assert wait_for(lambda: boot == [b'\x00'])
    assert emu.drive('drive_right').nmt == 0x7F
    assert emu.drive('drive_right')._raw(0x6007) == 1
    assert emu.drive('drive_left')._raw(0x6007) == 1


def test_controlword_by_sdo_acts_at_once_and_a_bad_mode_is_refused(rig: tuple) -> None:
    """A controlword written by SDO takes effect at once; an unsupported mode is aborted."""
    emu, node, _ = rig
    drv = emu.drive('drive_right')
    emu.tick(0.0)  # not ready to switch on -> switch on disabled
    assert drv.state == State.SWITCH_ON_DISABLED
    node.sdo[0x6040].raw = 0x06
    assert drv.state == State.READY_TO_SWITCH_ON
    assert node.sdo[0x6041].raw & 0x6F == 0x21
    with pytest.raises(canopen.SdoAbortedError):
        node.sdo[0x6060].raw = 3  # profile velocity: not supported
    with pytest.raises(canopen.SdoAbortedError):
        node.sdo[0x605A].raw = 9


def test_rpdo_of_the_wrong_length_is_not_applied(rig: tuple) -> None:
    """An RPDO one byte short is refused by the drive (counted), the state machine does not move."""
    emu, node, bus = rig
    drv = emu.drive('drive_right')
    node.nmt.send_command(0x01)
    assert wait_for(lambda: drv.nmt == 0x05)
    emu.tick(0.0)
    bus.send(can.Message(arbitration_id=0x201, data=struct.pack('<Hh', 0x06, 0)[:3], is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x080, data=b'', is_extended_id=False))
    assert wait_for(lambda: drv.stats['rx_rejected'] == 1 and drv.stats['syncs'] >= 1)
    assert drv.state == State.SWITCH_ON_DISABLED


def test_abort_connection_fault_option(rig: tuple) -> None:
    """0x6007 = 1: on the master's heartbeat lost the drive faults (EMCY 0x8130), torque off, brake closed."""
    emu, node, bus = rig
    drv = emu.drive('drive_right')
    node.sdo[0x6007].raw = 1
    node.sdo[0x1016][1].raw = 127 << 16 | 100
    node.nmt.send_command(0x01)
    assert wait_for(lambda: drv.nmt == 0x05)
    bus.send(can.Message(arbitration_id=0x77F, data=b'\x05', is_extended_id=False))
    t0 = time.monotonic()
    assert wait_for(lambda: drv.master_hb_at is not None)
    emu.tick(t0 + 0.05)
    assert drv.state != State.FAULT_REACTION_ACTIVE
    emu.tick(drv.master_hb_at + 0.2)
    assert drv.state == State.FAULT_REACTION_ACTIVE and drv.error_code == EMCY_HEARTBEAT
    emu.tick(drv.master_hb_at + 0.21)
    assert drv.state == State.FAULT
    assert emu.applied().hold_r and emu.applied().tau_r == 0.0
