"""The ``bus.*`` parameters of a node on the walker's CAN bus, and the settings they give.

:func:`bus_param_specs` declares them (wheel_drives, force_sensor, slope_sensor and
mock_hardware's ``bus`` interface); :func:`can_settings` checks a node's values and turns
them into a :class:`CanSettings` (the bus, the DBC, the driver's timing [s], the reopen
period [s]). No rclpy here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from walkassist_ros.can.bus import BusParams
from walkassist_ros.can.driver import DriverConfig
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.can.protocol import default_dbc
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.params import ParamSpec

__all__ = ['BUS_INTERFACES', 'PUBLISH_FROM', 'CanSettings', 'bus_param_specs', 'can_settings']

#: The ``bus.interface`` choices (python-can interface names).
BUS_INTERFACES = ('socketcan', 'virtual', 'remote')

#: Values of ``bus.publish_from``.
PUBLISH_FROM = ('receive', 'executor')


def bus_param_specs(interface: str = 'socketcan', channel: str = 'can0') -> list[ParamSpec]:
    """The ``bus.*`` parameters of a node on the walker's CAN bus (defaults: the robot's can0)."""
    return [
        ParamSpec('bus.interface', interface, 'python-can interface: socketcan (the robot), virtual (every node '
                  'in one process), remote (python-can-remote on 127.0.0.1, nodes in separate processes)', '',
                  choices=BUS_INTERFACES, read_only=True),
        ParamSpec('bus.channel', channel, 'socketcan: the network interface (can0); virtual: a channel name shared '
                  'by the nodes of one process; remote: ws://127.0.0.1:PORT/ of the python-can-remote server',
                  read_only=True),
        ParamSpec('bus.bitrate', 500000, 'bit rate (socketcan: set by the kernel with ip link, this is nominal)',
                  'bit/s', 10000, 1000000, read_only=True),
        ParamSpec('bus.dbc', str(default_dbc()), "CAN database describing every frame (default: the package's "
                  'config/walker.dbc)', read_only=True),
        ParamSpec('bus.counts_per_rev', 4096, 'encoder counts per wheel revolution of the drive feedback', '',
                  1, 2 ** 24, read_only=True),
        ParamSpec('bus.timeout_cycles', 5.0, 'a device is silent after this many of its DBC cycle times', '',
                  1.0, 1000.0, read_only=True),
        ParamSpec('bus.backoff_initial', 0.1, 'first back-off before a fault counts as recovered (doubles when '
                  'it recurs)', 's', 1e-3, 60.0, read_only=True),
        ParamSpec('bus.backoff_max', 5.0, 'longest back-off', 's', 1e-3, 600.0, read_only=True),
        ParamSpec('bus.reopen_period', 1.0, 'while the bus cannot be opened, retry this often (wall time)', 's',
                  0.01, 600.0, read_only=True),
        ParamSpec('bus.canopen', False, 'the bus also carries CANopen (drives.protocol cia402): the ids of its '
                  'predefined connection set are not reported as unknown frames', read_only=True),
        ParamSpec('bus.publish_from', 'receive', 'where a new reading is checked and published: receive = in '
                  "the CAN receive thread as its frame arrives (under the node's lock; the least latency), "
                  "executor = in the node's executor after a wake-up (one more hand-over)", '',
                  choices=PUBLISH_FROM, read_only=True),
    ]


@dataclass(frozen=True)
class CanSettings:
    """What a node's ``bus.*`` parameters say: the bus, the DBC, the driver's timing, the reopen period [s]."""

    bus: BusParams
    dbc: Path
    driver: DriverConfig
    reopen_period: float = 1.0


def can_settings(values: Mapping[str, Any], devices: tuple[str, ...]) -> CanSettings:
    """Settings from a node's parameter values; raises ParameterError with the reason for a bad combination."""
    try:
        bus = BusParams(str(values['bus.interface']), str(values['bus.channel']), int(values['bus.bitrate']))
    except CanLayerError as err:
        msg = f'parameter bus.*: {err}'
        raise ParameterError(msg) from err
    dbc = Path(str(values['bus.dbc'])) if values['bus.dbc'] else default_dbc()
    if not dbc.is_file():
        msg = f'parameter bus.dbc: no such file {dbc}'
        raise ParameterError(msg)
    if values['bus.backoff_max'] < values['bus.backoff_initial']:
        msg = 'parameter bus.backoff_max must be >= bus.backoff_initial'
        raise ParameterError(msg)
    try:
        driver = DriverConfig(counts_per_rev=int(values['bus.counts_per_rev']),
                              timeout_cycles=float(values['bus.timeout_cycles']),
                              backoff_initial=float(values['bus.backoff_initial']),
                              backoff_max=float(values['bus.backoff_max']), devices=devices,
                              ignore_canopen=bool(values.get('bus.canopen', False)))
    except CanLayerError as err:
        msg = f'parameter bus.*: {err}'
        raise ParameterError(msg) from err
    return CanSettings(bus, dbc, driver, float(values['bus.reopen_period']))
