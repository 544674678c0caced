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
(:class:`~walkassist_ros.nodes.dbc_sources.CanImuSource`: specific force only, so
angular_velocity_covariance[0] = -1; bus from the ``bus.*`` parameters or the
``bus`` constructor argument) and publishes each valid frame as it arrives (the
timer then only watches for silence and services the bus faults, which go to
/diagnostics as ``slope_sensor: can/<source>``); ``external`` (the default when an
:class:`~walkassist_ros.nodes.source_interfaces.ImuSource` is handed to the constructor, e.g.
the mock hardware's in-process accelerometer) reads that source at ``rate``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import can
from builtin_interfaces.msg import Time as TimeMsg
from sensor_msgs.msg import Imu

from walkassist_ros.can.protocol import SLOPE
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.bus_params import bus_param_specs
from walkassist_ros.nodes.checks import to_time_msg
from walkassist_ros.nodes.dbc_sources import CanImuSource
from walkassist_ros.nodes.params import ParamSpec
from walkassist_ros.nodes.sensor_base import SensorNode
from walkassist_ros.nodes.source_interfaces import ImuSource
from walkassist_ros.nodes.spin import run_node
from walkassist_ros.sim.devices import ImuSample

__all__ = ['SlopeSensor', 'fill_imu', 'imu_message', 'main']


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
    for i in (0, 4, 8):
        msg.linear_acceleration_covariance[i] = float(accel_variance)
    return fill_imu(msg, accel, gyro, gyro_variance)


def fill_imu(msg: Imu, accel: Sequence[float], gyro: Sequence[float] | None, gyro_variance: float) -> Imu:
    """``msg`` with specific force [m/s^2] and angular velocity [rad/s] (None: not measured, covariance -1).

    The fields that change from one reading to the next, filled in place (a reused message:
    the angular velocity and its covariance are set either way); returns ``msg``.
    """
    a = msg.linear_acceleration
    a.x, a.y, a.z = (float(v) for v in accel)
    w = msg.angular_velocity
    cov = msg.angular_velocity_covariance
    cov[:] = 0.0
    if gyro is None:
        w.x = w.y = w.z = 0.0
        cov[0] = -1.0
    else:
        w.x, w.y, w.z = (float(v) for v in gyro)
        for i in (0, 4, 8):
            cov[i] = float(gyro_variance)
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


class SlopeSensor(SensorNode):
    """The slope sensor's topic side; see the module docstring and :class:`SensorNode`."""

    HARDWARE_ID = 'slope_sensor'
    FRAME = SLOPE
    MSG_TYPE = Imu
    TOPIC = topics.IMU
    CAN_SOURCE = CanImuSource
    SOURCE_NAME = 'ImuSource'

    def __init__(self, source: ImuSource | None = None, *, node_name: str = 'slope_sensor',
                 bus: can.BusABC | None = None, clock: Callable[[], float] | None = None,
                 **kwargs: Any) -> None:
        """Declare the parameters, open the device side, start the timer (see :class:`SensorNode`)."""
        super().__init__(source, _specs(external=source is not None), node_name=node_name, bus=bus, clock=clock,
                         **kwargs)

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

    def message(self, sample: ImuSample, stamp: float) -> Imu:
        """The ``imu`` message of a valid sample stamped ``stamp`` [s]."""
        p = self._p
        return imu_message(sample.accel, sample.gyro, to_time_msg(stamp), p['frame_id'], p['accel_variance'],
                           p['gyro_variance'])


def main(args: list[str] | None = None) -> int:
    """Console entry point: ``ros2 run walkassist_ros slope_sensor``."""
    return run_node(SlopeSensor, args)
