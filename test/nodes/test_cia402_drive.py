"""wheel_drives with ``drives.protocol: cia402`` on a virtual bus against the emulated CiA 402 drives.

The node brings the drives up, passes a scripted controller's torques through its governor to the
RPDOs, publishes wheel_states from the TPDOs, and goes to its safe state (quick stop and holding
brake) on a drive fault, a silent drive or a silent controller; the parameters are checked at start.
Loops spin until a condition holds, bounded by a generous wall-clock deadline (no timing assertions).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from typing import Any

import can
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from mock_rig import Answerer, Probe, ros, spin_until  # type: ignore[import-not-found]
from rclpy.parameter import Parameter

from walkassist_ros.can.cia402_emulator import Cia402Emulator
from walkassist_ros.can.cia402_profile import State, Units
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.cia402_drive import Cia402WheelDrive, cia402_config, drives_param_specs
from walkassist_ros.nodes.wheel_drives import WheelDrives
from walkassist_ros.session.can_graph import can_bus_parameters

ERROR = DiagnosticStatus.ERROR[0]
OK = DiagnosticStatus.OK[0]
_seq = itertools.count()


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A virtual channel of this test alone."""
    return f'{request.node.name}-{os.getpid()}-{next(_seq)}'


@pytest.fixture
def drives(channel: str) -> Iterator[Cia402Emulator]:
    """Both drives on the channel, rolling at 2 rad/s, ticking on the wall clock."""
    bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    angle = [0.0]

    def wheels() -> tuple[tuple[float, float], tuple[float, float]]:
        angle[0] += 0.02
        return (angle[0], 2.0), (angle[0], 2.0)

    emu = Cia402Emulator(bus, wheels=wheels).start(0.002)
    try:
        yield emu
    finally:
        emu.stop()
        bus.shutdown()


def params(channel: str, **extra: Any) -> list[Parameter]:
    """bus.* on the channel, drives.protocol cia402, plus ``extra`` (dots as '__')."""
    return [*can_bus_parameters('virtual', channel), Parameter('drives.protocol', value='cia402'),
            *[Parameter(k.replace('__', '.'), value=v) for k, v in extra.items()]]


def saw(probe: Probe, name: str, level: int, text: str = '') -> bool:
    return any(n == name and lvl == level and text in msg for n, lvl, msg in probe.diag)


def last(probe: Probe, name: str) -> tuple[int, str] | None:
    found = [(lvl, msg) for n, lvl, msg in probe.diag if n == name]
    return found[-1] if found else None


def test_drives_parameters_are_declared_and_checked(channel: str) -> None:
    """drives.* carry descriptors; bad node ids, directions, EDS or quick-stop option stop the node with the reason."""
    names = {s.name for s in drives_param_specs()}
    assert {'drives.protocol', 'drives.node_ids', 'drives.eds', 'drives.gear_ratio', 'drives.sync_period',
            'drives.heartbeat_timeout', 'drives.quick_stop_option'} <= names
    with ros() as (ctx, _ex, nodes):
        for extra, match in (({'drives__node_ids': [4, 4]}, 'node_ids'), ({'drives__directions': [1, 0]},
                                                                          'directions'),
                             ({'drives__eds': '/nonexistent.eds'}, 'drives.eds'),
                             ({'drives__quick_stop_option': 0}, 'quick_stop_option'),
                             ({'drives__protocol': 'ethercat'}, 'drives.protocol')):
            with pytest.raises(ParameterError, match=match):
                nodes.append(WheelDrives(context=ctx, parameter_overrides=params(channel, **extra)))
        driver = WheelDrives(context=ctx, parameter_overrides=params(channel))
        nodes.append(driver)
        assert isinstance(driver.can_drive, Cia402WheelDrive)
        assert driver.can_drive.cycle == 0.01
        desc = driver.describe_parameter('drives.gear_ratio')
        assert desc.read_only and 'motor revolutions per wheel revolution' in desc.description


def test_cia402_config_takes_the_watchdog_as_the_deadline() -> None:
    """drive_watchdog becomes the drives' RPDO deadline; the units come from drives.*."""
    values = {s.name: s.default for s in drives_param_specs()}
    values.update({'drives.gear_ratio': 26.0, 'drives.counts_per_rev': 4096})
    cfg = cia402_config(values, rpdo_deadline=0.08)
    assert cfg.rpdo_deadline == 0.08 and cfg.units == Units(4096, 26.0, 1.0, 1e-3)
    with pytest.raises(ParameterError, match='rpdo_deadline'):
        cia402_config(values, rpdo_deadline=0.001)


def test_node_runs_the_drives_and_publishes_their_states(channel: str, drives: Cia402Emulator) -> None:
    """Torques through the governor to the RPDOs, wheel_states from the TPDOs, all diagnostics OK."""
    with ros() as (ctx, ex, nodes):
        probe = Probe(ctx)
        answerer = Answerer(ctx, lambda t, msg: (0.4, 0.4, False))
        driver = WheelDrives(context=ctx, parameter_overrides=params(channel, governor__standstill_speed=0.0,
                                                                     mode='passive'))
        nodes += [probe, answerer, driver]
        for n in nodes:
            ex.add_node(n)
        assert spin_until(ex, lambda: all(d.state == State.OPERATION_ENABLED for d in drives.drives.values()))
        assert spin_until(ex, lambda: len(probe.wheel) > 30)
        msg = probe.wheel[-1]
        assert list(msg.velocity) == pytest.approx([2.0, 2.0], abs=Units().velocity(1))
        assert spin_until(ex, lambda: last(probe, 'wheel_drives: safe_state') is not None
                          and last(probe, 'wheel_drives: safe_state')[0] == OK)
        # passive mode: the governor allows braking only; the driving 0.4 N m is clipped to zero
        assert drives.applied().torques == (0.0, 0.0)
        assert driver.governor.counts['clipped'] > 0


def test_drive_fault_puts_the_node_in_its_safe_state_and_recovers(channel: str, drives: Cia402Emulator) -> None:
    """A drive fault: can/drive_right ERROR, safe state; after the master's fault reset the torques pass again."""
    with ros() as (ctx, ex, nodes):
        probe = Probe(ctx)
        answerer = Answerer(ctx, lambda t, msg: (-0.3, -0.3, False))  # braking: inside every envelope
        driver = WheelDrives(context=ctx, parameter_overrides=params(channel, bus__backoff_initial=0.05))
        nodes += [probe, answerer, driver]
        for n in nodes:
            ex.add_node(n)
        assert spin_until(ex, lambda: drives.applied().tau_r < -0.2)
        drives.drive('drive_right').fault(0x3210)
        assert spin_until(ex, lambda: saw(probe, 'wheel_drives: can/drive_right', ERROR, 'fault'))
        assert spin_until(ex, lambda: saw(probe, 'wheel_drives: safe_state', ERROR, 'drive_right/device_fault'))
        assert spin_until(ex, lambda: drives.applied().tau_r < -0.2
                          and last(probe, 'wheel_drives: safe_state')[0] == OK)


def test_silent_drive_and_silent_controller(channel: str, drives: Cia402Emulator) -> None:
    """A silent drive is an ERROR and the safe state; a silent controller: the node's hold, quick stop."""
    with ros() as (ctx, ex, nodes):
        probe = Probe(ctx)
        answering = [True]
        answerer = Answerer(ctx, lambda t, msg: (-0.3, -0.3, False) if answering[0] else None)
        driver = WheelDrives(context=ctx, parameter_overrides=params(channel))
        nodes += [probe, answerer, driver]
        for n in nodes:
            ex.add_node(n)
        assert spin_until(ex, lambda: drives.applied().tau_l < -0.2)
        answering[0] = False  # the controller stops: command_timeout, then quick stop with the brake
        assert spin_until(ex, lambda: all(d.state == State.QUICK_STOP_ACTIVE for d in drives.drives.values()))
        assert drives.applied().locked
        answering[0] = True
        assert spin_until(ex, lambda: drives.applied().tau_l < -0.2)
        drives.faults['drive_left'].silent = True
        assert spin_until(ex, lambda: saw(probe, 'wheel_drives: can/drive_left', ERROR, 'silent'))
        assert spin_until(ex, lambda: saw(probe, 'wheel_drives: safe_state', ERROR, 'drive_left'))
        assert spin_until(ex, lambda: drives.drive('drive_right').state == State.QUICK_STOP_ACTIVE)
