"""The pose as the node measures it, for the simulated walk: wheel encoders and a gyro into the odometry.

The node (mpc_controller) does not know where the walker is: it runs
:class:`~walkassist_ros.control.odometry.WheelGyroOdometry` (equations O1-O12) on the wheel
positions of ``wheel_states`` and the yaw rate of ``imu``. :class:`SimOdometry` does the same
for ``walkassist sim --pose odometry``: at ``rate`` [Hz] (the mock's 200 Hz) it reads the
plant's wheel angles (phi_i = (s +- b_true (theta - theta_0)) / r_true [rad], the true wheels:
:meth:`~walkassist_ros.sim.plant.Plant.wheel_angles`) through encoders of ``encoder_counts``
counts per revolution (floor of the count, as :class:`~walkassist_ros.sim.sensors.Encoder`),
the true wheel speeds [rad/s] (the drives' own estimate) and the true yaw rate through a
:class:`~walkassist_ros.sim.sensors.Gyro`, and feeds them, gyro first as the mock publishes
``imu`` before ``wheel_states``, to the odometry, which uses the *model's* wheel radius r and
half track b. A plant whose wheels differ from the model (worn tyres, a wrong track) then
walks where the odometry believes it is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.odometry import OdometryParams, WheelGyroOdometry, counts_resolution
from walkassist_ros.sim.sensors import Encoder, Gyro

if TYPE_CHECKING:
    from walkassist_ros.control.params import Config
    from walkassist_ros.control.terrain import Terrain
    from walkassist_ros.sim.plant import Plant

__all__ = ['OdometrySensors', 'SimOdometry', 'node_odometry_params']


@dataclass(frozen=True, slots=True)
class OdometrySensors:
    """The sensors behind the simulated odometry (SI units).

    ``rate`` [Hz] of the wheel and gyro samples; ``encoder_counts`` per wheel revolution of the
    positions (0: ideal); ``gyro_noise`` [rad/s] per reading and ``gyro_bias`` [rad/s] of the
    yaw-rate gyro (``use_gyro`` False: no gyro, the wheels alone); ``seed`` of the gyro noise;
    ``wheel_radius_std`` [m] and ``half_track_std`` [m]: the remaining uncertainty of the model's
    r and b (O12) that the odometry is told (a calibration's, ``walkassist calibrate``).
    """

    rate: float = 200.0
    encoder_counts: int = 4096
    gyro_noise: float = 0.0
    gyro_bias: float = 0.0
    use_gyro: bool = True
    seed: int = 0
    wheel_radius_std: float = 0.0
    half_track_std: float = 0.0

    def __post_init__(self) -> None:
        """Validate: a finite rate > 0, counts >= 0, noises and standard deviations >= 0."""
        if not (math.isfinite(self.rate) and self.rate > 0.0):
            msg = f'odometry sample rate must be a finite number > 0 Hz, got {self.rate!r}'
            raise ParameterError(msg)
        counts_resolution(self.encoder_counts)
        for name in ('gyro_noise', 'wheel_radius_std', 'half_track_std'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f'odometry sensor {name} must be a finite number >= 0, got {value!r}'
                raise ParameterError(msg)
        if not math.isfinite(self.gyro_bias):
            msg = f'gyro bias must be finite, got {self.gyro_bias!r}'
            raise ParameterError(msg)


def node_odometry_params(config: Config, sensors: OdometrySensors) -> OdometryParams:
    """The OdometryParams mpc_controller builds with its default odom.* parameters, for ``config``'s robot.

    r and b are the model's (``config.robot``); the encoder resolution, the gyro use and the
    parameter uncertainty (O12) come from ``sensors``; the rest as the node's defaults
    (docs/nodes.md), the standstill speed [rad/s] from guidance.standstill_speed / r.
    """
    robot = config.robot
    return OdometryParams(
        robot.wheel_radius, robot.half_track, resolution=counts_resolution(sensors.encoder_counts),
        max_gap=1.0, stamp_slack=0.1, use_gyro=sensors.use_gyro,
        standstill_speed=config.guidance.standstill_speed / robot.wheel_radius,
        wheel_radius_stddev=sensors.wheel_radius_std, half_track_stddev=sensors.half_track_std)


class SimOdometry:
    """The odometry of a simulated walk (see the module docstring): call :meth:`sample` after each plant step."""

    def __init__(self, plant: Plant, params: OdometryParams, terrain: Terrain, sensors: OdometrySensors,
                 x: float, y: float, theta: float) -> None:
        """Start at (x [m], y [m], theta [rad]) on the model's ``terrain``; the first sample is at t = 0."""
        self.plant = plant
        self.sensors = sensors
        self.odometry = WheelGyroOdometry(params, terrain, x, y, theta)
        self._encoder = Encoder(sensors.encoder_counts)
        self._gyro = Gyro(sensors.gyro_noise, sensors.gyro_bias, sensors.seed + 3) if sensors.use_gyro else None
        self._period = 1.0 / sensors.rate
        self._next = 0.0
        self._n = 0

    def _positions(self) -> tuple[float, float]:
        phi_r, phi_l = self.plant.wheel_angles()
        if not self.sensors.encoder_counts:
            return phi_r, phi_l
        res = 2.0 * math.pi / self.sensors.encoder_counts
        return self._encoder.counts(phi_r) * res, self._encoder.counts(phi_l) * res

    def read(self, t: float) -> None:
        """One gyro and wheel sample of the plant's state now, stamped t [s] (skipped unless newer than the last)."""
        if not t > self.odometry.stamp:
            return
        s = self.plant.state
        if self._gyro is not None:
            self.odometry.add_gyro(t, self._gyro.read(0.0 if s.locked else s.omega)[2])
        self.odometry.update(t, self._positions(), self.plant.wheel_speeds())

    def sample(self, t: float) -> None:
        """Read the sensors if a sample is due at t [s] (every 1/rate s, at the first plant step at or after it)."""
        if t + 1e-12 >= self._next:
            self.read(t)
            self._n += 1
            self._next = self._n * self._period

    def pose(self) -> tuple[float, float, float]:
        """The believed (x [m], y [m], theta [rad])."""
        o = self.odometry
        return o.x, o.y, o.theta

    def summary(self) -> dict[str, float]:
        """The odometry's pose standard deviations [m, m, rad], x-y correlation [1] and distance [m] at the end."""
        p = self.odometry.pose_covariance()
        sx, sy = math.sqrt(max(p[0, 0], 0.0)), math.sqrt(max(p[1, 1], 0.0))
        return {'sigma_x': sx, 'sigma_y': sy, 'sigma_theta': math.sqrt(max(p[2, 2], 0.0)),
                'rho_xy': float(p[0, 1] / (sx * sy)) if sx > 0.0 and sy > 0.0 else 0.0,
                'distance': self.odometry.distance}
