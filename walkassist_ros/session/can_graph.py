"""The node graph through the CAN layer: mock_hardware on a bus, the real wheel_drives, force_sensor, slope_sensor.

:func:`build_can_hardware` builds, on one rclpy Context, the hardware side of the graph
as it runs on the robot, with the mock walker in place of the devices: ``mock_hardware``
with ``interface: bus`` (the drives and sensors answered by
:class:`~walkassist_ros.can.emulator.WalkerEmulator` on the simulated walker, at their DBC
rates, with the drives' watchdog) and the real ``wheel_drives``, ``force_sensor`` and
``slope_sensor`` with ``source: can``, all on one python-can virtual channel (each node
its own bus instance and Notifier, as separate processes would have). graph.py's
``run_graph(hardware='can')`` calls it in place of the topic-level mock. On simulated time
with the DBC drives the channel is synchronous
(:func:`~walkassist_ros.can.inprocess.set_synchronous`): a frame reaches the other nodes'
drivers in the sending thread (the executor's, or the mock's tick), so that an exchange
waits for no Notifier thread to wake; the Notifiers still read what a plain virtual bus sends.

Determinism in one process, on simulated time: the mock ticks the plant and the
emulator together (lock-step over the bus: after a tick that put both drives' feedback
frames on the bus it waits, at most ``lock_step_timeout`` s of wall time, until both
drives received a command, then integrates on). The receive stamps of the CAN nodes
come from ``clock`` = the mock's sim time (exact sample times, so the controller's
slot logic and odometry see the same stamps as at topic level) rather than from the
node clocks, which follow /clock a message late. The drives' feedback frames go out
before the force and slope frames of the same tick, so on a synchronous channel the
controller gets a sample's wheel states before its force and slope readings and a torque
uses the force of the previous frame (10 ms older); on a threaded channel (real time) the
Notifier threads decide that order, and the run's figures vary in the last digits, within
the tolerances the tests state.

:func:`bench_can_latency` measures the latency from a drive feedback frame to the
torque frame it causes, through wheel_drives, mpc_controller (and the sensors) in one
process.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

from walkassist_ros.can.inprocess import set_synchronous
from walkassist_ros.control.params import Config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.nodes.force_sensor import ForceSensor
from walkassist_ros.nodes.slope_sensor import SlopeSensor
from walkassist_ros.nodes.spin import parameters_of

__all__ = ['CanHardware', 'build_can_hardware', 'can_bus_parameters', 'unique_channel']

_seq = itertools.count()


def unique_channel(prefix: str = 'walker') -> str:
    """A virtual-bus channel name of its own (process id and a counter), so that runs do not meet."""
    return f'{prefix}-{os.getpid()}-{next(_seq)}'


def can_bus_parameters(interface: str = 'virtual', channel: str = 'walker', bitrate: int = 500000,
                       **extra: Any) -> list[Parameter]:
    """``bus.*`` parameter overrides (plus ``extra`` name=value, dots as '__')."""
    params = [Parameter('bus.interface', value=interface), Parameter('bus.channel', value=channel),
              Parameter('bus.bitrate', value=int(bitrate))]
    return params + [Parameter(k.replace('__', '.'), value=v) for k, v in extra.items()]


@dataclass
class CanHardware:
    """The hardware side of the CAN graph: the mock on the bus and the three driver nodes."""

    mock: Any
    driver: Any
    force: Any
    slope: Any
    channel: str
    nodes: list[Node] = field(default_factory=list)
    #: The drives' protocol: dbc, or cia402 (CANopen drives, brought up before the walk).
    protocol: str = 'dbc'

    def ready(self) -> bool:
        """The drives can be commanded: always for the DBC; CiA 402: both drives brought up by wheel_drives."""
        if self.protocol != 'cia402':
            return True
        master = self.driver.can_drive.link.driver
        return master is not None and master.configured()

    def start(self) -> None:
        """Start the mock's walk (built with ``autostart: false``)."""
        self.mock.start()


def build_can_hardware(context: rclpy.context.Context, config: Config, start: Pose2D, *,
                       channel: str | None = None, rate: float = 200.0, real_time: bool = False,
                       mock_overrides: Sequence[Parameter] = (), node_overrides: Sequence[Parameter] = (),
                       sim_time: bool = True, history: bool = True, protocol: str = 'dbc') -> CanHardware:
    """mock_hardware (interface bus, ``autostart: false``) and wheel_drives, force_sensor, slope_sensor on it.

    All on the virtual channel ``channel`` (default: :func:`unique_channel`). On simulated
    time (the mock publishes /clock; the three nodes use it and take their CAN receive
    stamps from the mock's sim time) unless ``sim_time`` is false. Call
    :meth:`CanHardware.start` once the controller has its route (and :meth:`CanHardware.ready`).
    ``protocol`` cia402: the mock's drives are CANopen CiA 402 drives (interface cia402), wheel_drives
    their master (``drives.protocol: cia402``), the sensors ignore the CANopen ids. On an exception
    the nodes built so far are destroyed.
    """
    if protocol not in ('dbc', 'cia402'):
        msg = f"protocol must be 'dbc' or 'cia402', got {protocol!r}"
        raise ValueError(msg)
    cia402 = protocol == 'cia402'
    from walkassist_ros.nodes.mock_hardware import MockHardware
    from walkassist_ros.nodes.wheel_drives import WheelDrives

    channel = channel or unique_channel()
    if sim_time and protocol == 'dbc':
        set_synchronous(channel)  # one process on simulated time: frames in the sender's thread
    bus = can_bus_parameters('virtual', channel)
    nodes: list[Node] = []
    try:
        mock = MockHardware(context=context, parameter_overrides=[
            *parameters_of(config, start__x=start.x, start__y=start.y, start__theta=start.theta,
                           rate=float(rate), real_time=bool(real_time), history=history, autostart=False,
                           interface='cia402' if cia402 else 'bus', use_sim_clock=bool(sim_time)),
            *bus, *mock_overrides])
        nodes.append(mock)
        common = [*bus, Parameter('source', value='can'), Parameter('use_sim_time', value=bool(sim_time)),
                  *([Parameter('bus.canopen', value=True)] if cia402 else []), *node_overrides]
        clock: Callable[[], float] | None = (lambda: mock.sim_time) if sim_time else None
        robot = config.robot  # the governor in wheel_drives judges with the run's own mode and robot
        driver = WheelDrives(context=context, clock=clock, parameter_overrides=[
            *common, Parameter('torque_limit', value=float(config.guidance.torque_limit)),
            Parameter('mode', value=config.mode.value), Parameter('robot.mass', value=float(robot.mass)),
            Parameter('robot.wheel_radius', value=float(robot.wheel_radius)),
            Parameter('robot.gravity', value=float(robot.gravity)),
            *([Parameter('drives.protocol', value='cia402')] if cia402 else [])])
        nodes.append(driver)
        force = ForceSensor(context=context, clock=clock, parameter_overrides=common)
        nodes.append(force)
        slope = SlopeSensor(context=context, clock=clock, parameter_overrides=common)
        nodes.append(slope)
    except Exception:
        for node in nodes:
            node.destroy_node()
        raise
    return CanHardware(mock, driver, force, slope, channel, nodes, protocol)
