"""slope_sensor: the walker's accelerometer (and gyro) at topic level, the slope measurement.

Topic side (final): every 1/``rate`` s on the node's clock it reads the newest
sample of its source, checks it (finite; each specific-force axis within
``max_accel`` m/s^2, each rate within ``max_gyro`` rad/s), stamps it (the
sample's own stamp, else the node's clock) and publishes ``imu``
(sensor_msgs/Imu in frame ``frame_id``: linear_acceleration = specific force
in body axes, angular_velocity, orientation unknown: orientation_covariance[0]
= -1; without a gyro angular_velocity_covariance[0] = -1 too). A refused
sample is not published; /diagnostics reports the device silent (no valid
sample for ``timeout`` s) or out of range, and OK again on recovery.

Device side (parameter ``source``): ``can`` (the default when no source object
is handed to the constructor) reads the SlopeSensor frames of the walker's bus
(:class:`~walkassist_ros.nodes.can_sources.CanImuSource`: specific force only, so
angular_velocity_covariance[0] = -1; bus from the ``bus.*`` parameters or the
``bus`` constructor argument) and publishes each valid frame as it arrives (the
timer then only watches for silence and services the bus faults, which go to
/diagnostics as ``slope_sensor: can/<source>``); ``external`` (the default when an
:class:`~walkassist_ros.nodes.sources.ImuSource` is handed to the constructor, e.g.
the mock hardware's in-process accelerometer) reads that source at ``rate``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from typing import Any

import can

from builtin_interfaces.msg import Time as TimeMsg
from rclpy.node import Node
from sensor_msgs.msg import Imu

from walkassist_ros.can.protocol import SLOPE
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.can_sources import CanAttachment, CanImuSource, bus_param_specs, can_settings
from walkassist_ros.nodes.common import (
    ERROR,
    OK,
    Diagnostics,
    ParamSpec,
    declare_parameters,
    install_validator,
    now_sec,
    run_node,
    to_time_msg,
)
from walkassist_ros.nodes.sources import ImuSample, ImuSource

__all__ = ['SlopeSensor', 'imu_message', 'main']


def imu_message(accel: Sequence[float], gyro: Sequence[float] | None, stamp: TimeMsg,
                frame_id: str = topics.FRAME_BASE, accel_variance: float = 1e-4,
                gyro_variance: float = 1e-6) -> Imu:
    """The ``imu`` message (no checks): specific force [m/s^2], angular velocity [rad/s] or None.

    Variances [(m/s^2)^2, (rad/s)^2] fill the diagonals; orientation is not measured
    (orientation_covariance[0] = -1), nor the angular velocity when ``gyro`` is None.
    """
    msg = Imu()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.orientation_covariance[0] = -1.0
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (float(a) for a in accel)
    for i in (0, 4, 8):
        msg.linear_acceleration_covariance[i] = float(accel_variance)
    if gyro is None:
        msg.angular_velocity_covariance[0] = -1.0
    else:
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(w) for w in gyro)
        for i in (0, 4, 8):
            msg.angular_velocity_covariance[i] = float(gyro_variance)
    return msg


def _specs(external: bool = False) -> list[ParamSpec]:
    """The node's parameters; ``source`` defaults to external when a source object is handed in, else can."""
    return [
        ParamSpec('rate', 200.0, 'rate at which the sensor is read and imu published', 'Hz', 1.0, 5000.0,
                  read_only=True),
        ParamSpec('timeout', 0.1, 'no valid sample for this long: sensor reported silent', 's', 0.001, 10.0),
        ParamSpec('max_accel', 4.0 * 9.81, 'a specific-force axis beyond this magnitude is refused', 'm/s^2',
                  1e-3, 1e4),
        ParamSpec('max_gyro', 8.7, 'an angular-rate axis beyond this magnitude is refused', 'rad/s', 1e-3, 1e4),
        ParamSpec('accel_variance', 1e-4, 'variance of each specific-force axis (covariance diagonal)',
                  '(m/s^2)^2', 1e-12, 1e3),
        ParamSpec('gyro_variance', 1e-6, 'variance of each angular-rate axis (covariance diagonal)',
                  '(rad/s)^2', 1e-12, 1e3),
        ParamSpec('frame_id', topics.FRAME_BASE, 'frame of the published Imu'),
        ParamSpec('source', 'external' if external else 'can', 'where the readings come from: can = the '
                  'SlopeSensor frames on the bus (bus.*); external = an ImuSource handed to the node in process '
                  '(the mock hardware)', '', choices=('can', 'external'), read_only=True),
        *bus_param_specs(),
    ]


class SlopeSensor(Node):
    """The slope sensor's topic side; see the module docstring."""

    def __init__(self, source: ImuSource | None = None, *, node_name: str = 'slope_sensor',
                 bus: can.BusABC | None = None, clock: Callable[[], float] | None = None,
                 **kwargs: Any) -> None:
        """Declare the parameters, open the device side, start the timer.

        ``source``: an external ImuSource; ``bus``: a python-can bus to use with
        ``source: can`` instead of opening one from ``bus.*`` (it stays the caller's);
        ``clock`` [s]: time base of the CAN receive stamps, timeouts and back-offs
        (default: the node's clock). ``kwargs`` go to rclpy's Node (context=, ...).
        Raises ParameterError for bad parameters.
        """
        super().__init__(node_name, **kwargs)
        #: Serialises the timer, the command callback and the CAN wake-ups (MultiThreadedExecutor).
        self._cb_lock = threading.RLock()
        self._specs = _specs(external=source is not None)
        self._p = declare_parameters(self, self._specs)
        install_validator(self, self._specs, on_change=self._p.update)
        self._diag = Diagnostics(self, hardware_id='slope_sensor')
        self._can_source: CanImuSource | None = None
        self._can: CanAttachment | None = None
        if self._p['source'] == 'can':
            if source is not None:
                msg = 'parameter source is can but an ImuSource object was handed to the node (use external)'
                raise ParameterError(msg)
            source = self._can_source = CanImuSource(can_settings(self._p, (SLOPE,)), bus=bus,
                                                     clock=clock or (lambda: now_sec(self)))
        self._source = source
        self._pub = self.create_publisher(Imu, topics.IMU, topics.CONTROL_QOS)
        self._start = now_sec(self)
        self._last_valid: float | None = None
        self._ticks = 0
        #: Counters: samples published / refused (for tests and diagnostics).
        self.counts = {'published': 0, 'refused': 0}
        if source is None:
            self._diag.set('device', ERROR, 'no data source configured')
        self._timer = self.create_timer(1.0 / self._p['rate'], self._on_timer)
        if self._can_source is not None:
            self._can = CanAttachment(self, self._diag, self._can_source.link, self._on_data,
                                      self._cb_lock)

    def destroy_node(self) -> None:
        """Stop the CAN side (Notifier, the bus if the node opened it), then destroy the node."""
        if self._can_source is not None:
            self._can_source.close()
        super().destroy_node()

    def check(self, sample: ImuSample) -> str | None:
        """Why ``sample`` is refused, or None."""
        if len(sample.accel) != 3 or (sample.gyro is not None and len(sample.gyro) != 3):
            return 'accel and gyro must have 3 axes'
        values = (*sample.accel, *(sample.gyro or ()))
        if not all(math.isfinite(v) for v in values):
            return f'value not finite: {values}'
        for axis, a in zip('xyz', sample.accel):
            if abs(a) > self._p['max_accel']:
                return f'specific force {axis} {a:.4g} m/s^2 out of range (<= {self._p["max_accel"]:.4g})'
        for axis, w in zip('xyz', sample.gyro or ()):
            if abs(w) > self._p['max_gyro']:
                return f'angular rate {axis} {w:.4g} rad/s out of range (<= {self._p["max_gyro"]:.4g})'
        return None

    def _on_timer(self) -> None:
        with self._cb_lock:
            self._timer_tick()

    def _timer_tick(self) -> None:
        now = now_sec(self)
        self._ticks += 1
        if self._ticks % max(1, round(self._p['rate'])) == 0:
            self._diag.publish()  # once a second
        if self._can is not None:
            self._can.service()
        if self._source is None:
            return
        if self._start <= 0.0:
            self._start = now  # simulated time had not started at construction
        self._read(now, from_timer=True)

    def _on_data(self) -> None:
        """A new CAN reading arrived: publish it now (frame rate, low latency)."""
        if self._source is not None:
            self._read(now_sec(self), from_timer=False)

    def _read(self, now: float, from_timer: bool) -> None:
        assert self._source is not None
        sample = self._source.read()
        if sample is None:
            if not from_timer:
                return
            since = self._last_valid if self._last_valid is not None else self._start
            if now - since > self._p['timeout']:
                self._diag.set('device', ERROR, f'sensor silent for more than {self._p["timeout"]:.3f} s')
            return
        reason = self.check(sample)
        if reason is not None:
            self.counts['refused'] += 1
            self._diag.set('device', ERROR, f'reading refused: {reason}', {'refused': self.counts['refused']})
            return
        stamp = sample.stamp if sample.stamp is not None and sample.stamp > 0.0 else now
        if stamp <= 0.0:
            return  # no clock yet (simulated time not started)
        p = self._p
        self._pub.publish(imu_message(sample.accel, sample.gyro, to_time_msg(stamp), p['frame_id'],
                                      p['accel_variance'], p['gyro_variance']))
        self._last_valid = now
        self.counts['published'] += 1
        self._diag.set('device', OK, 'readings arriving')


def main(args: list[str] | None = None) -> int:
    """Console entry point: ``ros2 run walkassist_ros slope_sensor``."""
    return run_node(SlopeSensor, args)
