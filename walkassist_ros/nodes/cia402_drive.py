"""The CiA 402 drive backend of wheel_drives (``drives.protocol: cia402``): two CANopen drives as a WheelDrive.

:class:`Cia402WheelDrive` is to :class:`~walkassist_ros.can.cia402.Cia402Master`
what :class:`~walkassist_ros.nodes.can_sources.CanWheelDrive` is to the DBC's
:class:`~walkassist_ros.can.driver.WalkerBus`: both are a
:class:`~walkassist_ros.nodes.bus_link.DriveBackend` on a
:class:`~walkassist_ros.nodes.bus_link.BusLink`, so that wheel_drives's
command stream (held command, cyclic repeats, command timeout, safe state),
its safety governor and its fault board are the same for both protocols.
``read()`` gives a :class:`WheelSample` once both drives delivered their TPDO
pair since the previous read (position and velocity converted to the wheel,
effort = the torque actual 0x6077 at the wheel, zero unless Operation
Enabled); ``command()`` sends both RPDOs (hold: quick stop and the holding
brake). The ``drives.*`` parameters (:func:`drives_param_specs`) say which
protocol, and for CiA 402 the node ids, EDS file, units and timing;
``drive_watchdog`` is written to the drives as their RPDO deadline.
No rclpy here except the parameter specs.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can

from walkassist_ros.can.bus import BusParams
from walkassist_ros.can.cia402 import Cia402Config, Cia402Master
from walkassist_ros.can.cia402_profile import Units, default_eds, load_eds
from walkassist_ros.can.driver import WheelReading
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.bus_link import BusLink, DriveBackend, OnUpdate
from walkassist_ros.nodes.params import ParamSpec

__all__ = ['DRIVE_PROTOCOLS', 'Cia402Link', 'Cia402WheelDrive', 'cia402_config', 'drive_emulation_specs',
           'drives_param_specs']

#: Values of ``drives.protocol``.
DRIVE_PROTOCOLS = ('dbc', 'cia402')
_D = Cia402Config()


def _ids(value: Any) -> str | None:
    v = list(value)
    if len(v) != 2 or not all(isinstance(i, int) and 1 <= i <= 127 for i in v) or v[0] == v[1]:
        return f'drives.node_ids must be two different node ids in [1, 127] (right, left), got {v!r}'
    return None


def _dirs(value: Any) -> str | None:
    v = list(value)
    if len(v) != 2 or any(d not in (1, -1) for d in v):
        return f'drives.directions must be two of 1 / -1 (right, left), got {v!r}'
    return None


def _eds(value: Any) -> str | None:
    if value and not Path(str(value)).is_file():
        return f'drives.eds: no such file {value}'
    return None


def drive_emulation_specs() -> list[ParamSpec]:
    """The ``drives.*`` parameters that the master and the emulated drives (mock_hardware) must agree on."""
    u = _D.units
    return [
        ParamSpec('drives.node_ids', list(_D.node_ids), 'CiA 402: CANopen node ids of the right and the left drive',
                  check=_ids, read_only=True),
        ParamSpec('drives.master_id', _D.master_id, "CiA 402: the master's node id (its heartbeat, consumed by the "
                  'drives)', '', 1, 127, read_only=True),
        ParamSpec('drives.eds', '', "CiA 402: EDS file of the drives ('': the package's config/cia402_drive.eds)",
                  check=_eds, read_only=True),
        ParamSpec('drives.counts_per_rev', u.counts_per_rev, 'CiA 402: encoder increments per motor revolution '
                  '(0x6064)', '', 1, 2 ** 30, read_only=True),
        ParamSpec('drives.gear_ratio', u.gear_ratio, 'CiA 402: motor revolutions per wheel revolution', '', 1e-3,
                  1e6, read_only=True),
        ParamSpec('drives.velocity_unit', u.velocity_unit, 'CiA 402: motor rpm per unit of velocity actual 0x606C '
                  '(1: rpm)', 'rpm', 1e-9, 1e6, read_only=True),
        ParamSpec('drives.rated_torque_unit', u.rated_torque_unit, "CiA 402: N m per unit of the motor's rated "
                  'torque 0x6076 (CiA 402: mN m = 0.001; check the drive manual)', 'N m', 1e-12, 1.0, read_only=True),
        ParamSpec('drives.directions', list(_D.directions), 'CiA 402: +1 / -1 per wheel (right, left); -1 for a '
                  'drive whose positive torque drives its wheel backwards', check=_dirs, read_only=True),
        ParamSpec('drives.sync_period', _D.sync_period, 'CiA 402: SYNC period (the command cycle; every PDO is '
                  'synchronous)', 's', 0.001, 1.0, read_only=True),
    ]


def drives_param_specs() -> list[ParamSpec]:
    """The ``drives.*`` parameters of wheel_drives (all read-only)."""
    return [
        ParamSpec('drives.protocol', 'dbc', 'how the wheel drives are spoken to: dbc = the DriveR/DriveL frames of '
                  'bus.dbc; cia402 = CANopen drives with the CiA 402 profile (drives.*)', '',
                  choices=DRIVE_PROTOCOLS, read_only=True),
        *drive_emulation_specs(),
        ParamSpec('drives.heartbeat_period', _D.heartbeat_period, "CiA 402: the drives' heartbeat period "
                  '(written to 0x1017)', 's', 0.001, 65.0, read_only=True),
        ParamSpec('drives.heartbeat_timeout', _D.heartbeat_timeout, 'CiA 402: no heartbeat of a drive for this '
                  'long: heartbeat lost (ERROR, safe state)', 's', 0.002, 65.0, read_only=True),
        ParamSpec('drives.master_heartbeat_period', _D.master_heartbeat_period, "CiA 402: the master's heartbeat "
                  'period', 's', 0.001, 65.0, read_only=True),
        ParamSpec('drives.master_heartbeat_timeout', _D.master_heartbeat_timeout, "CiA 402: the drives' consumer "
                  "timeout of the master's heartbeat (0x1016): then they quick-stop (0x6007 = 3)", 's', 0.002, 65.0,
                  read_only=True),
        ParamSpec('drives.tpdo_timeout_cycles', _D.tpdo_timeout_cycles, 'CiA 402: a drive whose TPDOs stop for this '
                  'many SYNC periods is silent (ERROR, safe state)', '', 1.0, 1000.0, read_only=True),
        ParamSpec('drives.quick_stop_option', _D.quick_stop_option, 'CiA 402: quick stop option code written to '
                  '0x605A (6: quick-stop ramp, stay in Quick Stop Active; 1..4 end in Switch On Disabled; 0, '
                  'coasting, is refused)', '', 1, 8, read_only=True),
        ParamSpec('drives.torque_slope', _D.torque_slope, 'CiA 402: torque slope 0x6087 in profile torque mode (the '
                  'fallback when a drive lacks cyclic synchronous torque)', 'per mille/s', 1, 2 ** 32 - 1,
                  read_only=True),
        ParamSpec('drives.transition_timeout', _D.transition_timeout, 'CiA 402: a state transition the drive does '
                  'not take within this time is refused (ERROR)', 's', 0.001, 60.0, read_only=True),
        ParamSpec('drives.fault_reset_attempts', _D.fault_reset_attempts, 'CiA 402: fault resets tried on a drive '
                  'fault before the master gives up', '', 0, 100, read_only=True),
        ParamSpec('drives.fault_reset_delay', _D.fault_reset_delay, 'CiA 402: wait before each fault reset', 's',
                  0.001, 60.0, read_only=True),
        ParamSpec('drives.sdo_timeout', _D.sdo_timeout, 'CiA 402: SDO response timeout at bring-up (wall clock)',
                  's', 0.01, 10.0, read_only=True),
        ParamSpec('drives.retry_period', _D.retry_period, 'CiA 402: a failed bring-up is retried this often (wall '
                  'clock)', 's', 0.01, 600.0, read_only=True),
    ]


def cia402_config(values: Mapping[str, Any], *, rpdo_deadline: float, poll_period: float | None = None,
                  backoff_initial: float = 0.1, backoff_max: float = 5.0) -> Cia402Config:
    """The master's configuration from ``drives.*`` values (missing: the defaults); ParameterError with the reason."""
    defaults = {spec.name: spec.default for spec in drives_param_specs()}
    values = {**defaults, **values}
    eds = Path(str(values['drives.eds'])) if values['drives.eds'] else default_eds()
    try:
        return Cia402Config(
            node_ids=tuple(int(i) for i in values['drives.node_ids']), eds=eds,  # type: ignore[arg-type]
            master_id=int(values['drives.master_id']),
            units=Units(int(values['drives.counts_per_rev']), float(values['drives.gear_ratio']),
                        float(values['drives.velocity_unit']), float(values['drives.rated_torque_unit'])),
            directions=tuple(int(d) for d in values['drives.directions']),  # type: ignore[arg-type]
            sync_period=float(values['drives.sync_period']),
            heartbeat_period=float(values['drives.heartbeat_period']),
            heartbeat_timeout=float(values['drives.heartbeat_timeout']),
            master_heartbeat_period=float(values['drives.master_heartbeat_period']),
            master_heartbeat_timeout=float(values['drives.master_heartbeat_timeout']),
            rpdo_deadline=float(rpdo_deadline), tpdo_timeout_cycles=float(values['drives.tpdo_timeout_cycles']),
            quick_stop_option=int(values['drives.quick_stop_option']),
            torque_slope=int(values['drives.torque_slope']),
            transition_timeout=float(values['drives.transition_timeout']),
            fault_reset_attempts=int(values['drives.fault_reset_attempts']),
            fault_reset_delay=float(values['drives.fault_reset_delay']),
            sdo_timeout=float(values['drives.sdo_timeout']), retry_period=float(values['drives.retry_period']),
            backoff_initial=float(backoff_initial), backoff_max=float(backoff_max), poll_period=poll_period)
    except CanLayerError as err:
        msg = f'parameters drives.*: {err}'
        raise ParameterError(msg) from err


class Cia402Link(BusLink[Cia402Master]):
    """The node's bus and CiA 402 master; see :class:`~walkassist_ros.nodes.bus_link.BusLink`.

    The EDS is loaded at once (ParameterError if it is bad).
    """

    def __init__(self, bus_params: BusParams, config: Cia402Config, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic, reopen_period: float = 1.0,
                 on_update: OnUpdate | None = None) -> None:
        """Check the EDS, try to open the bus and start the master."""
        try:
            for nid in config.node_ids:
                load_eds(config.eds, nid)
        except CanLayerError as err:
            msg = f'parameter drives.eds: {err}'
            raise ParameterError(msg) from err
        self.config = config
        super().__init__(bus_params, reopen_period=reopen_period, bus=bus, clock=clock, on_update=on_update)

    def _start(self, bus: can.BusABC) -> Cia402Master:
        return Cia402Master(bus, self.config, clock=self.clock, on_update=self._updated)


class Cia402WheelDrive(DriveBackend):
    """The two CiA 402 drives as a DriveBackend: TPDO pairs in, RPDOs out (see the module doc).

    ``command()``: both RPDOs [N m at the wheels]; ``hold``: quick stop and the holding brake.
    """

    link: Cia402Link

    def __init__(self, bus_params: BusParams, config: Cia402Config, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic, reopen_period: float = 1.0) -> None:
        """See :class:`Cia402Link`."""
        super().__init__()
        self.link = Cia402Link(bus_params, config, bus=bus, clock=clock, reopen_period=reopen_period,
                               on_update=self._latest.put)
        #: The command cycle [s]: the SYNC period.
        self.cycle = config.sync_period

    def _effort(self, right: WheelReading, left: WheelReading) -> tuple[float, float]:
        """The torque actual 0x6077 at the wheels [N m]."""
        return right.torque, left.torque
