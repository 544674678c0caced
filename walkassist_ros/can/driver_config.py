"""The parameters of the DBC bus driver (:class:`~walkassist_ros.can.driver.WalkerBus`), checked on construction."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from walkassist_ros.can.errors import CanLayerInitializationError
from walkassist_ros.can.protocol import DEVICES

__all__ = ['DriverConfig']


@dataclass(frozen=True)
class DriverConfig:
    """Parameters of :class:`WalkerBus` (times in s)."""

    #: Encoder counts per wheel revolution (the drive's feedback Position signal).
    counts_per_rev: int = 4096
    #: A frame stream is silent after this many of its DBC cycle times.
    timeout_cycles: float = 5.0
    #: Timeout of a frame whose DBC gives no cycle time.
    default_timeout: float = 0.1
    #: Per-frame timeouts by DBC frame name, overriding the above.
    timeouts: Mapping[str, float] = field(default_factory=dict)
    backoff_initial: float = 0.1
    backoff_factor: float = 2.0
    backoff_max: float = 5.0
    #: A condition that keeps occurring is reported again at most this often.
    report_interval: float = 1.0
    #: Period of the internal monitor thread that checks timeouts; None: the caller calls check().
    monitor_period: float | None = 0.01
    #: Timeout of one bus.send().
    send_timeout: float = 0.005
    #: Which devices this instance listens to and watches (a sensor node may take one).
    devices: tuple[str, ...] = DEVICES
    #: Size of the fault queue; the oldest report is dropped when full.
    queue_size: int = 1000
    #: Time [s] a drive may take to follow a command (release its brake) before its status counts against it.
    status_grace: float = 0.03
    #: Position change [rad] a feedback frame may show beyond what its velocity explains.
    position_tolerance: float = 0.05
    #: Consecutive implausible but mutually consistent positions after which the position is re-based.
    position_rebase_frames: int = 3
    #: The bus also carries CANopen (CiA 402 drives): ids of its predefined connection set that the DBC does
    #: not define are ignored instead of reported as unknown.
    ignore_canopen: bool = False

    def __post_init__(self) -> None:
        """Validate."""
        def pos(name: str, v: float) -> None:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                msg = f'CAN driver parameter {name} must be a positive finite number, got {v!r}'
                raise CanLayerInitializationError(msg)
        pos('counts_per_rev', self.counts_per_rev)
        pos('timeout_cycles', self.timeout_cycles)
        pos('default_timeout', self.default_timeout)
        pos('backoff_initial', self.backoff_initial)
        pos('backoff_max', self.backoff_max)
        pos('report_interval', self.report_interval)
        pos('send_timeout', self.send_timeout)
        pos('status_grace', self.status_grace)
        pos('position_tolerance', self.position_tolerance)
        if not (isinstance(self.position_rebase_frames, int) and 1 <= self.position_rebase_frames <= 1000):
            msg = f'CAN driver parameter position_rebase_frames must be an integer in [1, 1000], ' \
                  f'got {self.position_rebase_frames!r}'
            raise CanLayerInitializationError(msg)
        for k, v in self.timeouts.items():
            pos(f'timeouts[{k!r}]', v)
        if self.monitor_period is not None:
            pos('monitor_period', self.monitor_period)
        if not (math.isfinite(self.backoff_factor) and self.backoff_factor >= 1.0):
            msg = f'CAN driver parameter backoff_factor must be >= 1, got {self.backoff_factor!r}'
            raise CanLayerInitializationError(msg)
        if self.backoff_max < self.backoff_initial:
            msg = 'CAN driver parameter backoff_max must be >= backoff_initial'
            raise CanLayerInitializationError(msg)
        bad = [d for d in self.devices if d not in DEVICES]
        if bad or not self.devices:
            msg = f'CAN driver devices must be a non-empty subset of {DEVICES}, got {self.devices!r}'
            raise CanLayerInitializationError(msg)
