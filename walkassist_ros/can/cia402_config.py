"""The parameters of the CiA 402 master (:class:`~walkassist_ros.can.cia402.Cia402Master`), checked on construction.

Times in s; docs/nodes.md (``drives.*``) names each one as a node parameter.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from walkassist_ros.can.cia402_profile import Units, default_eds
from walkassist_ros.can.errors import CanLayerInitializationError

__all__ = ['Cia402Config', 'with_units']


@dataclass(frozen=True)
class Cia402Config:
    """Parameters of :class:`Cia402Master` (times in s; see docs/nodes.md, ``drives.*``)."""

    #: CANopen node ids of the right and the left drive.
    node_ids: tuple[int, int] = (1, 2)
    #: EDS file of the drives (one for both).
    eds: Path = field(default_factory=default_eds)
    #: The master's own node id (its heartbeat, which the drives consume).
    master_id: int = 127
    units: Units = field(default_factory=Units)
    #: +1 / -1 per wheel (right, left): a drive that turns backwards for "forward" gets -1.
    directions: tuple[int, int] = (1, 1)
    #: SYNC period; every TPDO and RPDO is synchronous to it.
    sync_period: float = 0.01
    #: The drives' heartbeat producer period (0x1017).
    heartbeat_period: float = 0.05
    #: The master's consumer timeout of a drive's heartbeat.
    heartbeat_timeout: float = 0.15
    #: The master's own heartbeat period.
    master_heartbeat_period: float = 0.05
    #: The drives' consumer timeout of the master's heartbeat (0x1016).
    master_heartbeat_timeout: float = 0.15
    #: The drives' RPDO deadline (RPDO1 event timer): no RPDO for this long and the drive quick-stops.
    rpdo_deadline: float = 0.1
    #: A drive whose TPDOs stop for this many SYNC periods is silent.
    tpdo_timeout_cycles: float = 5.0
    #: 0x605A written to the drives (1..8; 6: quick-stop ramp, stay in Quick Stop Active).
    quick_stop_option: int = 6
    #: 0x6087 for profile torque mode [per mille of rated torque per s].
    torque_slope: int = 100_000
    #: A commanded transition not taken within this time is refused.
    transition_timeout: float = 0.1
    fault_reset_attempts: int = 3
    #: Wait before (each) fault reset.
    fault_reset_delay: float = 0.1
    #: SDO response timeout (wall clock).
    sdo_timeout: float = 0.3
    #: A failed bring-up is retried this often (wall clock).
    retry_period: float = 1.0
    backoff_initial: float = 0.1
    backoff_factor: float = 2.0
    backoff_max: float = 5.0
    report_interval: float = 1.0
    queue_size: int = 1000
    #: None: the cycle thread sleeps until the next SYNC on the (wall) clock; a period [s, wall]: it polls the
    #: clock that often (a simulated clock, which does not move with the wall).
    poll_period: float | None = None
    #: Timeout of one bus.send().
    send_timeout: float = 0.005

    def __post_init__(self) -> None:
        """Validate (CanLayerInitializationError naming the parameter)."""
        def bad(name: str, value: Any, want: str) -> None:
            msg = f'CiA 402 parameter {name} must be {want}, got {value!r}'
            raise CanLayerInitializationError(msg)

        ids = tuple(self.node_ids)
        if len(ids) != 2 or not all(isinstance(i, int) and 1 <= i <= 127 for i in ids) or ids[0] == ids[1]:
            bad('node_ids', self.node_ids, 'two different node ids in [1, 127]')
        if not (isinstance(self.master_id, int) and 1 <= self.master_id <= 127) or self.master_id in ids:
            bad('master_id', self.master_id, "a node id in [1, 127] other than the drives'")
        if len(self.directions) != 2 or any(d not in (1, -1) for d in self.directions):
            bad('directions', self.directions, 'two of +1 / -1')
        u = self.units
        if not (isinstance(u.counts_per_rev, int) and 1 <= u.counts_per_rev <= 2 ** 30):
            bad('counts_per_rev', u.counts_per_rev, 'an integer in [1, 2^30]')
        for name, v in (('gear_ratio', u.gear_ratio), ('velocity_unit', u.velocity_unit),
                        ('rated_torque_unit', u.rated_torque_unit)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 1e6):
                bad(name, v, 'a positive finite number')
        for name in ('sync_period', 'heartbeat_period', 'heartbeat_timeout', 'master_heartbeat_period',
                     'master_heartbeat_timeout', 'rpdo_deadline', 'tpdo_timeout_cycles', 'transition_timeout',
                     'fault_reset_delay', 'sdo_timeout', 'retry_period', 'backoff_initial', 'backoff_max',
                     'report_interval', 'send_timeout'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                bad(name, v, 'a positive finite number')
        for name in ('heartbeat_period', 'master_heartbeat_period', 'master_heartbeat_timeout', 'rpdo_deadline'):
            ms = getattr(self, name) * 1e3
            if not 1 <= round(ms) <= 65535:
                bad(name, getattr(self, name), 'between 1 ms and 65.535 s (a 16-bit ms object)')
        if not 0.001 <= self.sync_period <= 1.0:
            bad('sync_period', self.sync_period, 'in [0.001, 1] s')
        if self.heartbeat_timeout <= self.heartbeat_period:
            bad('heartbeat_timeout', self.heartbeat_timeout, 'longer than heartbeat_period')
        if self.master_heartbeat_timeout <= self.master_heartbeat_period:
            bad('master_heartbeat_timeout', self.master_heartbeat_timeout, 'longer than master_heartbeat_period')
        if self.rpdo_deadline < 2 * self.sync_period:
            bad('rpdo_deadline', self.rpdo_deadline, 'at least two SYNC periods')
        if not (isinstance(self.quick_stop_option, int) and 1 <= self.quick_stop_option <= 8):
            bad('quick_stop_option', self.quick_stop_option, 'an integer in [1, 8] (0 lets the wheel coast)')
        if not (isinstance(self.torque_slope, int) and 1 <= self.torque_slope <= 2 ** 32 - 1):
            bad('torque_slope', self.torque_slope, 'an integer in [1, 2^32 - 1]')
        if not (isinstance(self.fault_reset_attempts, int) and 0 <= self.fault_reset_attempts <= 100):
            bad('fault_reset_attempts', self.fault_reset_attempts, 'an integer in [0, 100]')
        if not (math.isfinite(self.backoff_factor) and self.backoff_factor >= 1.0):
            bad('backoff_factor', self.backoff_factor, '>= 1')
        if self.backoff_max < self.backoff_initial:
            bad('backoff_max', self.backoff_max, '>= backoff_initial')
        if self.poll_period is not None and not (math.isfinite(self.poll_period) and self.poll_period > 0):
            bad('poll_period', self.poll_period, 'None or a positive time')

    @property
    def tpdo_timeout(self) -> float:
        """Silence [s] after which a drive's TPDOs count as missing."""
        return self.tpdo_timeout_cycles * self.sync_period


def with_units(config: Cia402Config, **changes: Any) -> Cia402Config:
    """A copy of ``config`` with unit fields changed (``counts_per_rev``, ``gear_ratio``, ``velocity_unit``)."""
    return dataclasses.replace(config, units=dataclasses.replace(config.units, **changes))
