"""The CiA 402 master against the emulated drives on the virtual bus: bring-up, supervision, recovery, units.

Every test waits (bounded, wall clock) for an outcome and asserts on it: which state, which
condition, which value; none asserts how fast (docs/can.md, "CiA 402").
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from cia402_rig import Rig, fast, settle

from walkassist_ros.can.cia402 import Cia402Master
from walkassist_ros.can.cia402_config import Cia402Config
from walkassist_ros.can.cia402_profile import (
    CST,
    PROFILE_TORQUE,
    State,
    Units,
    controlword_toward,
    default_eds,
    load_eds,
    state_of,
)
from walkassist_ros.can.emulated_drive import EMCY_HEARTBEAT
from walkassist_ros.can.errors import CanLayerInitializationError, EdsError

R, L = 'drive_right', 'drive_left'


@pytest.fixture
def rig(bus_pair: tuple[can.BusABC, can.BusABC]) -> Iterator[Rig]:
    """The rig with short back-offs, both drives brought up and enabled at 0.1 N m."""
    with Rig(bus_pair, fast()) as running:
        running.torques = (0.1, 0.1)
        assert settle(running.enabled)
        yield running


@pytest.fixture
def pushing(bus_pair: tuple[can.BusABC, can.BusABC]) -> Iterator[Rig]:
    """The rig with the default configuration, both drives enabled at 0.5 N m."""
    with Rig(bus_pair) as running:
        running.torques = (0.5, 0.5)
        assert settle(running.enabled)
        yield running


# ----------------------------------------------------------------------------- pure functions

@pytest.mark.parametrize(('sw', 'state'), [(0x0000, State.NOT_READY_TO_SWITCH_ON), (0x0250, State.SWITCH_ON_DISABLED),
                                           (0x0231, State.READY_TO_SWITCH_ON), (0x0233, State.SWITCHED_ON),
                                           (0x0237, State.OPERATION_ENABLED), (0x0217, State.QUICK_STOP_ACTIVE),
                                           (0x020F, State.FAULT_REACTION_ACTIVE), (0x0208, State.FAULT),
                                           (0x02B7, State.OPERATION_ENABLED)])
def test_statusword_decoding(sw: int, state: State) -> None:
    """Each CiA 402 statusword pattern names its state (voltage, remote and warning bits aside)."""
    assert state_of(sw) == state


def test_undefined_statusword_is_no_state() -> None:
    """A bit pattern CiA 402 does not define is no state (the master drops it)."""
    assert state_of(0xFFFF) is None


def test_controlword_path_to_operation_enabled_and_the_hold() -> None:
    """Enable walks SOD -> RTSO -> SO -> OE one transition a cycle; the hold from OE is quick stop."""
    assert controlword_toward(State.SWITCH_ON_DISABLED, True) == (0x06, State.READY_TO_SWITCH_ON)
    assert controlword_toward(State.READY_TO_SWITCH_ON, True) == (0x07, State.SWITCHED_ON)
    assert controlword_toward(State.SWITCHED_ON, True) == (0x0F, State.OPERATION_ENABLED)
    assert controlword_toward(State.OPERATION_ENABLED, False) == (0x02, State.QUICK_STOP_ACTIVE)
    assert controlword_toward(State.QUICK_STOP_ACTIVE, True, 6) == (0x0F, State.OPERATION_ENABLED)
    assert controlword_toward(State.QUICK_STOP_ACTIVE, True, 2) == (0x00, State.SWITCH_ON_DISABLED)
    assert controlword_toward(State.FAULT, True)[0] == 0x00  # a fault reset is the master's decision, not this


def test_units_round_trip() -> None:
    """Wheel torque, angle and speed through the drive's units and back (gear ratio, rated torque, rpm)."""
    u = Units(counts_per_rev=4096, gear_ratio=26.0, velocity_unit=0.1)
    assert u.torque(u.permille(1.3, 128.0), 128.0) == pytest.approx(1.3)
    assert u.torque(1000, 128.0) == pytest.approx(0.128 * 26.0)  # rated torque 128 mN m at the motor
    assert Units(gear_ratio=26.0, rated_torque_unit=1e-6).torque(1000, 128_000.0) == pytest.approx(0.128 * 26.0)
    assert u.position(u.counts(2.0)) == pytest.approx(2.0, abs=2 * math.pi / (4096 * 26))
    assert u.velocity(u.velocity_raw(1.7)) == pytest.approx(1.7, abs=u.velocity(1))


@pytest.mark.parametrize(('change', 'match'), [
    ({'node_ids': (3, 3)}, 'node_ids'), ({'master_id': 1}, 'master_id'), ({'quick_stop_option': 0}, 'coast'),
    ({'directions': (1, 2)}, 'directions'), ({'sync_period': math.nan}, 'sync_period'),
    ({'heartbeat_timeout': 0.01}, 'heartbeat_timeout'), ({'rpdo_deadline': 0.005}, 'rpdo_deadline'),
    ({'units': Units(gear_ratio=0.0)}, 'gear_ratio')])
def test_bad_configuration_is_refused(change: dict, match: str) -> None:
    """Every bad setting is refused with its name."""
    import dataclasses

    with pytest.raises(CanLayerInitializationError, match=match):
        dataclasses.replace(Cia402Config(), **change)


def test_wrong_eds_is_refused(tmp_path: Path) -> None:
    """An EDS without the target torque object, or no EDS at all, is a clear error before anything runs."""
    text = default_eds().read_text()
    broken = tmp_path / 'no_torque.eds'
    broken.write_text(text.replace('[6071]', '[6171]').replace('=0x6071', '=0x6171'))
    with pytest.raises(EdsError, match=r'0x6071 \(target torque\)'):
        load_eds(broken, 1)
    with pytest.raises(EdsError, match='does not exist'):
        load_eds(tmp_path / 'missing.eds', 1)
    garbage = tmp_path / 'garbage.eds'
    garbage.write_text('[1000\nthis is not an EDS')
    with pytest.raises(EdsError, match='cannot read'):
        load_eds(garbage, 1)


def test_master_refuses_a_wrong_eds(bus_pair: tuple[can.BusABC, can.BusABC], tmp_path: Path) -> None:
    """The master does not start with an EDS that lacks what it maps."""
    text = default_eds().read_text()
    broken = tmp_path / 'no_status.eds'
    broken.write_text(text.replace('[6041]', '[6141]').replace('=0x6041', '=0x6141'))
    with pytest.raises(EdsError, match='statusword'):
        Cia402Master(bus_pair[0], Cia402Config(eds=broken), start=False)


# ----------------------------------------------------------------------------- bring-up

def test_bring_up_maps_pdos_and_sets_the_safe_reactions(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Bring-up: CST, 0x6007 = 3, 0x605A as set, heartbeats and the deadline, the PDO maps, NMT operational."""
    with Rig(bus_pair) as rig:
        rig.torques = (0.4, 0.4)
        assert settle(rig.enabled), (rig.states(), rig.master.active_faults())
        for dev in (R, L):
            drv = rig.emu.drive(dev)
            assert drv.nmt == 0x05
            assert drv.mode() == CST
            assert drv._raw(0x6007) == 3 and drv._raw(0x605A) == 6
            assert drv._raw(0x1017) == 50 and drv._raw(0x1016, 1) == (127 << 16 | 150)
            assert drv._raw(0x1400, 5) == 100  # the RPDO deadline
            assert [drv._raw(0x1A01, i) for i in (1, 2)] == [0x60640020, 0x606C0020]
            assert rig.master.axis_info(dev)['rated_torque_mNm'] == 100
        assert not rig.errors()


@pytest.mark.parametrize('start', list(State))
def test_bring_up_from_every_state(bus_pair: tuple[can.BusABC, can.BusABC], start: State) -> None:
    """Whatever state the drives are in when the master starts (a fault included), both end in Operation Enabled."""
    def put(emu: object) -> None:
        for drv in emu.drives.values():  # type: ignore[attr-defined]
            drv.state = start
            if start in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                drv.error_code = 0x2310

    with Rig(bus_pair, fast(fault_reset_delay=0.02), before_start=put) as rig:
        rig.torques = (0.2, -0.2)
        assert settle(rig.enabled), (start, rig.states(), rig.master.active_faults())
        assert settle(lambda: not rig.errors()), rig.errors()
        assert settle(lambda: rig.emu.applied().torques == (pytest.approx(0.2), pytest.approx(-0.2)))
        a = rig.emu.applied()
        assert (a.hold_r, a.hold_l) == (False, False)


def test_hold_is_quick_stop_with_the_brake_and_release_reenables(pushing: Rig) -> None:
    """The hold puts both drives in Quick Stop Active (no torque, brake closed); releasing enables them again."""
    pushing.hold = True
    assert settle(lambda: pushing.states() == (State.QUICK_STOP_ACTIVE, State.QUICK_STOP_ACTIVE))
    a = pushing.emu.applied()
    assert a.locked and a.torques == (0.0, 0.0)
    pushing.hold = False
    assert settle(pushing.enabled)
    assert not pushing.errors()


def test_profile_torque_fallback(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A drive without cyclic synchronous torque runs in profile torque (4) with the torque slope set."""
    with Rig(bus_pair, emulator={'supported_modes': 0x08}) as rig:
        rig.torques = (0.3, 0.3)
        assert settle(rig.enabled)
        assert rig.master.axis_info(R)['mode'] == PROFILE_TORQUE
        assert rig.emu.drive(R)._raw(0x6087) == 100_000
        assert settle(lambda: rig.emu.applied().tau_r == pytest.approx(0.3))


def test_drive_without_a_torque_mode_is_not_brought_up(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """No torque mode at all: bring-up fails with the reason, no RPDO goes out, the drives stay braked."""
    with Rig(bus_pair, emulator={'supported_modes': 0x01}) as rig:
        assert settle(lambda: rig.active(R, 'bring_up') is not None
                      and 'neither cyclic synchronous nor profile torque' in rig.active(R, 'bring_up').message)
        assert not rig.master.configured()
        assert not rig.master.send_torque(1.0, 1.0)
        assert rig.emu.applied().locked


def test_not_a_cia402_device_is_refused(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A device type other than profile 402 (a wrong node id, a wrong EDS) fails bring-up with the reason."""
    with Rig(bus_pair, emulator={'device_type': 0x00000191}) as rig:
        assert settle(lambda: rig.active(L, 'bring_up') is not None
                      and 'not CiA 402' in rig.active(L, 'bring_up').message)
        assert not rig.master.configured(L)


def test_node_that_never_answers(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A node id with no drive behind it: bring-up reports no SDO answer and keeps retrying; the other drive runs."""
    config = fast(node_ids=(1, 9), sdo_timeout=0.05, retry_period=0.1)
    with Rig(bus_pair, config, emulator={'node_ids': (1, 2)}) as rig:
        assert settle(lambda: rig.active(L, 'bring_up') is not None
                      and 'no SDO answer' in rig.active(L, 'bring_up').message)
        assert settle(lambda: rig.master.configured(R))
        assert settle(lambda: rig.master.stats['bring_ups'] >= 3)  # retried
        assert not rig.master.configured(L)


_SETTINGS = [('refuse_write', 'refused 0x6007'), ('ignore_write', '0x6007 reads back 1')]


@pytest.mark.parametrize(('fault', 'match'), _SETTINGS)
def test_drive_that_refuses_or_drops_the_safe_reaction(bus_pair: tuple[can.BusABC, can.BusABC],
                                                       fault: str, match: str) -> None:
    """0x6007 refused, or taken but not kept: the read-back catches it, the drive is not brought up."""
    def put(emu: object) -> None:
        getattr(emu.faults[R], fault).add(0x6007)  # type: ignore[attr-defined]

    with Rig(bus_pair, before_start=put) as rig:
        assert settle(lambda: rig.active(R, 'bring_up') is not None and match in rig.active(R, 'bring_up').message)
        assert not rig.master.configured(R)


def test_reboot_is_brought_up_again(rig: Rig) -> None:
    """A drive that reboots (boot-up message, defaults back) is configured again and re-enabled."""
    rig.emu.drive(R).boot()
    assert settle(lambda: rig.master.stats['bring_ups'] >= 3)
    assert settle(rig.enabled)
    assert rig.emu.drive(R)._raw(0x6007) == 3


# ----------------------------------------------------------------------------- supervision

def test_heartbeat_loss(rig: Rig) -> None:
    """No heartbeat from a drive: ERROR heartbeat (its readings invalid); back after the back-off when it returns."""
    rig.emu.faults[L].no_heartbeat = True
    assert settle(lambda: rig.active(L, 'heartbeat') is not None)
    assert 'heartbeat lost' in rig.active(L, 'heartbeat').message
    assert not rig.master.wheel(L).valid
    rig.emu.faults[L].no_heartbeat = False
    assert settle(lambda: rig.active(L, 'heartbeat') is None)
    assert settle(lambda: rig.master.wheel(L).valid)


def test_silent_drive(rig: Rig) -> None:
    """A drive that says nothing any more: TPDO watchdog and heartbeat both ERROR, readings invalid."""
    rig.emu.faults[R].silent = True
    assert settle(lambda: rig.active(R, 'timeout') is not None and rig.active(R, 'heartbeat') is not None)
    assert 'no TPDO pair' in rig.active(R, 'timeout').message
    assert not rig.master.wheel(R).valid
    assert rig.master.wheel(L).valid


def test_short_pdo_is_dropped(rig: Rig) -> None:
    """A TPDO one byte short is refused (ERROR format, readings invalid), not decoded."""
    rig.emu.faults[R].short_tpdo = True
    assert settle(lambda: rig.active(R, 'format') is not None)
    assert 'TPDO1 has 4 bytes, expected 5' in rig.active(R, 'format').message
    assert settle(lambda: rig.active(R, 'timeout') is not None)  # no complete pair any more
    rig.emu.faults[R].short_tpdo = False
    assert settle(lambda: not rig.errors())


@pytest.mark.parametrize(('device', 'fault', 'value', 'kind', 'text'), [
    (L, 'bad_statusword', True, 'format', 'no CiA 402 state'),
    (R, 'mode_display', 8, 'mode', 'mode display 8'),
], ids=['undefined_statusword', 'mode_display'])
def test_undefined_statusword_or_mode_display_is_an_error(rig: Rig, device: str, fault: str, value: object,
                                                          kind: str, text: str) -> None:
    """A statusword that is no CiA 402 state (its TPDO dropped), or a mode display other than the mode set: ERROR."""
    setattr(rig.emu.faults[device], fault, value)
    assert settle(lambda: rig.active(device, kind) is not None)
    assert text in rig.active(device, kind).message


def test_warning_and_internal_limit_bits(rig: Rig) -> None:
    """The warning bit and internal limit active are WARN conditions; they clear when the bits do."""
    rig.emu.faults[R].warning = True
    rig.emu.faults[R].internal_limit = True
    assert settle(lambda: rig.active(R, 'warning') is not None and rig.active(R, 'torque_limited') is not None)
    assert rig.active(R, 'warning').level == 1 and not rig.errors()
    rig.emu.faults[R].warning = False
    rig.emu.faults[R].internal_limit = False
    assert settle(lambda: rig.active(R, 'warning') is None and rig.active(R, 'torque_limited') is None)


def test_refused_transition(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A drive that will not enter Operation Enabled: ERROR refused naming the state and the controlword."""
    def put(emu: object) -> None:
        emu.faults[R].refuse.add(State.OPERATION_ENABLED)  # type: ignore[attr-defined]

    with Rig(bus_pair, fast(), before_start=put) as rig:
        rig.torques = (0.1, 0.1)
        assert settle(lambda: rig.active(R, 'refused') is not None)
        f = rig.active(R, 'refused')
        assert 'switched on' in f.message and '0x000F' in f.message and 'operation enabled' in f.message
        assert rig.emu.applied().hold_r
        rig.emu.faults[R].refuse.clear()
        assert settle(rig.enabled)
        assert settle(lambda: rig.active(R, 'refused') is None)


def test_drive_leaving_operation_enabled_by_itself(rig: Rig) -> None:
    """Statusword flips to Switch On Disabled while enabling was asked: ERROR disabled; the master re-enables."""
    with rig.emu.drive(L).lock:
        rig.emu.drive(L).state = State.SWITCH_ON_DISABLED
    assert settle(lambda: any(f.source == L and f.kind == 'disabled' and f.active for f in rig.faults))
    assert settle(rig.enabled)
    assert settle(lambda: rig.active(L, 'disabled') is None)


def test_drive_fault_and_its_reset(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A drive fault: ERROR device_fault with the EMCY code; the master resets it and enables the drive again."""
    with Rig(bus_pair, fast(fault_reset_delay=0.05)) as rig:
        rig.torques = (0.3, 0.3)
        assert settle(rig.enabled)
        rig.emu.drive(R).fault(0x4310)  # excess temperature
        assert settle(lambda: any(f.source == R and f.kind == 'device_fault' and f.active for f in rig.faults))
        assert any(f.source == R and f.kind == 'emcy' and '0x4310' in f.message for f in rig.faults)
        assert settle(rig.enabled)
        assert settle(lambda: rig.active(R, 'device_fault') is None)
        assert rig.emu.drive(R).error_code == 0


def test_persistent_fault_gives_up(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """A fault that resets do not clear: the master tries fault_reset_attempts times, says so, and stops."""
    with Rig(bus_pair, fast(fault_reset_delay=0.02, fault_reset_attempts=2)) as rig:
        rig.torques = (0.3, 0.3)
        assert settle(rig.enabled)
        rig.emu.faults[L].persistent_fault = True
        rig.emu.drive(L).fault(0x2310)
        assert settle(lambda: rig.active(L, 'device_fault') is not None
                      and 'gave up' in rig.active(L, 'device_fault').message)
        assert rig.emu.drive(L).state == State.FAULT
        assert rig.emu.applied().hold_l and rig.emu.applied().tau_l == 0.0


def test_emcy_heartbeat_code_reported(rig: Rig) -> None:
    """An EMCY is reported with its code and class."""
    rig.emu.drive(R)._emcy(EMCY_HEARTBEAT, 0x10)
    assert settle(lambda: rig.active(R, 'emcy') is not None)
    assert 'monitoring / communication' in rig.active(R, 'emcy').message


def test_non_finite_torque_holds(pushing: Rig) -> None:
    """A NaN torque: ERROR and the hold for both drives (quick stop, brake), never a push."""
    pushing.torques = (math.nan, 0.5)
    assert settle(lambda: pushing.states() == (State.QUICK_STOP_ACTIVE, State.QUICK_STOP_ACTIVE))
    assert pushing.active('command', 'non_finite') is not None
    assert pushing.emu.applied().locked


# ----------------------------------------------------------------------------- the master goes silent

def test_silent_master_quick_stops_the_drives(pushing: Rig) -> None:
    """The master stops (no SYNC, RPDO or heartbeat): the drives quick-stop by 0x6007 and close the brake."""
    pushing.stop()  # the master, its commands and everything else from it
    pushing.emu.start(0.002)  # the drives keep running
    assert settle(lambda: all(d.state == State.QUICK_STOP_ACTIVE for d in pushing.emu.drives.values()))
    a = pushing.emu.applied()
    assert a.locked and a.torques == (0.0, 0.0) and a.watchdog_r and a.watchdog_l
    pushing.emu.stop()


def test_commands_stop_but_heartbeat_goes_on(pushing: Rig) -> None:
    """The RPDOs stop while SYNC and heartbeat go on: the RPDO deadline quick-stops the drives."""
    pushing.commanding = False
    assert settle(lambda: all(d.state == State.QUICK_STOP_ACTIVE for d in pushing.emu.drives.values()))
    assert 'no RPDO' in pushing.emu.drive(R).aborted
    pushing.commanding = True  # the master back: it enables them again
    assert settle(pushing.enabled)


# ----------------------------------------------------------------------------- units on the bus

def test_torque_round_trip(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Commanded wheel torque -> per mille of rated torque -> the wheel torque the drive applies: never more."""
    units = Units(counts_per_rev=4096, gear_ratio=26.0, velocity_unit=1.0)
    with Rig(bus_pair, Cia402Config(units=units, directions=(1, -1)), emulator={'rated_torque': 128}) as rig:
        step = units.torque(1, 128.0)
        for tau in (0.0, 0.5, -1.234, 3.3):
            rig.torques = (tau, tau)
            assert settle(lambda t=tau: rig.enabled() and abs(rig.emu.applied().tau_r - t) < step
                          and abs(rig.emu.applied().tau_l - t) < step), (tau, rig.emu.applied())
            a = rig.emu.applied()
            assert abs(a.tau_r) <= abs(tau) + 1e-12 and abs(a.tau_l) <= abs(tau) + 1e-12
            assert settle(lambda t=tau: abs(rig.master.wheel(L).torque - t) < step)  # torque actual back
        perm = rig.emu.drive(L).torque_raw
        assert perm == -int(units.permille(3.3, 128.0))  # the mirrored drive gets the negated per mille


def test_position_velocity_round_trip_with_wrap(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    """Wheel angle and speed through increments (across the int32 wrap-around) and rpm come back as sent."""
    units = Units(counts_per_rev=4096, gear_ratio=26.0, velocity_unit=0.1)
    offsets = ((1 << 31) - 5000, -(1 << 31) + 5000)
    with Rig(bus_pair, Cia402Config(units=units, directions=(1, -1)),
             emulator={'position_offsets': offsets}) as rig:
        rig.torques = (0.0, 0.0)
        assert settle(rig.enabled)
        start_r, start_l = rig.master.wheel(R).position, rig.master.wheel(L).position
        res = 2 * math.pi / (4096 * 26)
        for k in range(1, 40):
            angle = 0.05 * k  # 0.05 rad = 1356 increments a step: across the wrap after 4 steps
            rig.wheels = [(angle, 1.5), (angle, 1.5)]
            assert settle(lambda a=angle: abs(rig.master.wheel(R).position - start_r - a) < 2 * res
                          and abs(rig.master.wheel(L).position - start_l - a) < 2 * res)
        assert rig.master.wheel(R).velocity == pytest.approx(1.5, abs=units.velocity(1))
        assert rig.master.wheel(L).velocity == pytest.approx(1.5, abs=units.velocity(1))
        raw = rig.emu.drive(R)._live()[0x6064]
        assert raw < 0  # the right drive's increments did wrap
