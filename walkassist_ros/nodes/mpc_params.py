"""mpc_controller's parameters: its own specs (beside the library Config's), their values, and a change of them.

:class:`ControllerParameters` is a mixin of :class:`~walkassist_ros.nodes.mpc_controller.MpcController`:
a change sets the values that the torque callback reads as the node's attributes.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping
from typing import Any

from rclpy.timer import Timer

from walkassist_ros.control.errors import PlanningError
from walkassist_ros.control.guidance import Guidance
from walkassist_ros.control.odometry import OdometryParams, WheelGyroOdometry, counts_resolution
from walkassist_ros.control.params import Config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.slope import SlopeEstimator
from walkassist_ros.control.terrain import Terrain
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.diagnostics import ERROR, Diagnostics
from walkassist_ros.nodes.params import ParamSpec, config_from_values, parameter_values

__all__ = ['NODE_SPECS', 'ControllerParameters', 'odometry_params', 'watchdog_period']

#: Node-level parameters (beside the library Config's robot.*, guidance.*, mode, terrain.*).
NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec('initial_pose.x', 0.0, 'odometry start x', 'm', -1e4, 1e4),
    ParamSpec('initial_pose.y', 0.0, 'odometry start y', 'm', -1e4, 1e4),
    ParamSpec('initial_pose.theta', math.pi / 2, 'odometry start heading', 'rad', -2 * math.pi, 2 * math.pi),
    ParamSpec('initial_pose.trusted', True, 'initial_pose.* is where the walker stands when the node starts; false: '
              'no guidance until a pose arrives on initialpose (or is resumed from pose_file)', read_only=True),
    ParamSpec('pose_file', 'auto', 'file that keeps the pose (and the wheel positions) so that a controller '
              'restarted after a crash resumes from it; auto: $ROS_HOME/walkassist/<node>.pose.json (ROS_HOME '
              'defaults to ~/.ros); empty: off', read_only=True),
    ParamSpec('resume.max_wheel_motion', 2.0, 'largest wheel turn since the saved pose that a resume dead-reckons; '
              'beyond it the pose is unknown', 'rad', 0.0, 1e3),
    ParamSpec('max_future', 0.02, 'largest amount an input stamp may lie ahead of the node clock (beyond: refused)',
              's', 0.0, 1.0),
    ParamSpec('limits.max_wheel_accel', 400.0, 'a wheel-speed change faster than this between samples is '
              'implausible: the sample is refused', 'rad/s^2', 1.0, 1e6),
    ParamSpec('max_age.wheel_states', 0.1, 'largest age of a wheel_states stamp still used', 's', 1e-3, 10.0),
    ParamSpec('max_age.user_force', 0.1, 'largest age of a user_force stamp still used', 's', 1e-3, 10.0),
    ParamSpec('max_age.imu', 0.1, 'largest age of an imu stamp still used', 's', 1e-3, 10.0),
    ParamSpec('limits.max_wheel_speed', 50.0, 'wheel speeds beyond this are invalid input', 'rad/s', 1e-3, 1e4),
    ParamSpec('limits.max_force', 300.0, 'handle forces beyond +-this are invalid input', 'N', 1.0, 1e5),
    ParamSpec('limits.max_specific_force', 40.0, 'imu specific force magnitudes beyond this are invalid', 'm/s^2',
              1.0, 1e3),
    ParamSpec('speed_limit', 1.2, 'above this walking speed the brake gain is raised to fault.brake_gain', 'm/s',
              0.01, 10.0),
    ParamSpec('fault.ramp_time', 0.5, 'time over which the active torque ramps to zero on a sensor fault', 's',
              0.0, 60.0),
    ParamSpec('fault.brake_gain', 2.0, 'fixed brake gain while wheel states or imu are stale / invalid',
              'N m s/rad', 0.0, 1e3),
    ParamSpec('accel_filter', 0.05, 'time constant of the v_dot estimate used to compensate the imu', 's',
              0.0, 10.0),
    ParamSpec('slope_filter', 0.05, 'time constant of the low-pass filter on the imu slope estimate (breaks the '
              "loop through gravity compensation and the walker's own acceleration)", 's', 0.0, 10.0),
    ParamSpec('odom.decimation', 5, 'publish odom on every n-th wheel-state sample (5: 40 Hz at 200 Hz samples)', '',
              1, 1000),
    ParamSpec('odom.position_noise', 0.01, 'distance drift of the wheels (slip, radius): standard deviation per '
              'sqrt(distance travelled)', 'm/sqrt(m)', 0.0, 10.0),
    ParamSpec('odom.heading_noise', 0.01, 'heading drift of the wheels (slip): standard deviation per sqrt(distance '
              'travelled)', 'rad/sqrt(m)', 0.0, 10.0),
    ParamSpec('odom.track_stddev', 0.02, "relative uncertainty of the wheels' turn (half track, wheel radii)", '',
              0.0, 1.0),
    ParamSpec('odom.encoder_counts', 4096, 'encoder counts per wheel revolution of wheel_states.position (the '
              "counts' rounding in the wheel/gyro weighting; 0: ideal)", '', 0, 2 ** 24),
    ParamSpec('odom.position_tolerance', 0.05, 'a wheel position change this much beyond what the wheel speeds '
              'explain is a jump: that interval is dead-reckoned from the speeds', 'rad', 1e-6, 100.0),
    ParamSpec('odom.gyro', True, "fuse the imu's yaw rate (angular_velocity.z) into the heading when it has one"),
    ParamSpec('odom.gyro_noise', 5e-4, "the gyro's angle random walk", 'rad/s/sqrt(Hz)', 0.0, 1.0),
    ParamSpec('odom.gyro_bias_stddev', 1e-3, 'standard deviation of the gyro bias before the first standstill',
              'rad/s', 0.0, 1.0),
    ParamSpec('odom.gyro_bias_walk', 1e-5, 'random walk of the gyro bias', 'rad/s/sqrt(s)', 0.0, 1.0),
    ParamSpec('odom.disagreement_window', 1.0, 'time constant of the wheel/gyro disagreement window', 's',
              0.01, 600.0),
    ParamSpec('odom.disagreement_warn', 0.005, 'wheel/gyro disagreement rate beyond which /diagnostics warns '
              '(wheel slip, a wrong half track or wheel radius)', 'rad/s', 0.0, 10.0),
    ParamSpec('odom.speed_stddev', 0.005, 'standard deviation of the speed v', 'm/s', 0.0, 10.0),
    ParamSpec('odom.turn_rate_stddev', 0.01, "standard deviation of the wheels' turn rate omega", 'rad/s', 0.0, 10.0),
    ParamSpec('odom.wheel_radius_std', 0.0, 'remaining uncertainty (standard deviation) of robot.wheel_radius, as '
              'walkassist calibrate writes it: the pose covariance grows with it along the distance travelled '
              '(control/odometry.py O12); 0: exact', 'm', 0.0, 0.5),
    ParamSpec('odom.half_track_std', 0.0, 'remaining uncertainty (standard deviation) of robot.half_track, as '
              'walkassist calibrate writes it: the heading covariance grows with it as the wheels turn (O12); '
              '0: exact', 'm', 0.0, 1.0),
    ParamSpec('async_step', True, 'run the guidance step in its own callback after the torque of the slot '
              'sample is out (that sample keeps the previous gains); false: inline before it, as walkassist sim'),
    ParamSpec('plan.samples', 20, 'poses of the predicted plan (nav_msgs/Path)', '', 2, 1000),
    ParamSpec('odom.publish_tf', True, 'publish odom -> base_link on /tf with each odom message (as '
              "diff_drive_controller's enable_odom_tf)", read_only=True),
    ParamSpec('frame_prefix', '', "put in front of the odom and base_link frame ids (e.g. 'walker1/'), as "
              "robot_state_publisher's frame_prefix", read_only=True, check=topics.check_frame_prefix),
)


def odometry_params(v: Mapping[str, Any], config: Config) -> OdometryParams:
    """The odometry's parameters (control/odometry.py) from odom.*, max_age.*, limits.* and the robot geometry.

    ``v``: the node's parameter values by name (ages in s, speeds in rad/s, filters in s).
    """
    robot = config.robot
    max_age_wheel = float(v['max_age.wheel_states'])
    return OdometryParams(
        robot.wheel_radius, robot.half_track, position_noise=float(v['odom.position_noise']),
        heading_noise=float(v['odom.heading_noise']), track_stddev=float(v['odom.track_stddev']),
        resolution=counts_resolution(int(v['odom.encoder_counts'])),
        position_tolerance=float(v['odom.position_tolerance']), max_gap=10.0 * max_age_wheel,
        stamp_slack=max_age_wheel,
        max_wheel_speed=float(v['limits.max_wheel_speed']), use_gyro=bool(v['odom.gyro']),
        gyro_noise=float(v['odom.gyro_noise']), gyro_bias_stddev=float(v['odom.gyro_bias_stddev']),
        gyro_bias_walk=float(v['odom.gyro_bias_walk']), gyro_max_age=float(v['max_age.imu']),
        standstill_speed=config.guidance.standstill_speed / robot.wheel_radius,
        disagreement_window=float(v['odom.disagreement_window']), accel_filter=float(v['accel_filter']),
        turn_rate_stddev=float(v['odom.turn_rate_stddev']),
        wheel_radius_stddev=float(v['odom.wheel_radius_std']), half_track_stddev=float(v['odom.half_track_std']))


def watchdog_period(v: Mapping[str, Any]) -> float:
    """Period [s] of the input watchdog: half the shortest max_age.* (at least 1 ms)."""
    ages = (float(v['max_age.wheel_states']), float(v['max_age.imu']), float(v['max_age.user_force']))
    return max(1e-3, min(ages) / 2.0)


class ControllerParameters:
    """The controller's parameter values and their changes (a mixin: see the module docstring)."""

    # the node's state a change renews (set in MpcController.__init__)
    diagnostics: Diagnostics
    _lock: threading.Lock
    _specs: list[ParamSpec]
    _config_specs: list[ParamSpec]
    _values: dict[str, Any]
    _config: Config
    _guidance: Guidance
    _terrain: Terrain
    _route: tuple[Pose2D, ...]
    _next_step: float
    _odom: WheelGyroOdometry
    _timer: Timer
    _watchdog: Timer
    _new_load: Callable[[], None]
    get_logger: Callable[[], Any]

    def _apply_node_values(self, v: dict[str, Any]) -> None:
        """The node-level parameter values [s, rad/s, N, m/s^2, N m s/rad] the callbacks read."""
        self._max_age_wheel = float(v['max_age.wheel_states'])
        self._max_age_force = float(v['max_age.user_force'])
        self._max_age_imu = float(v['max_age.imu'])
        self._max_wheel_speed = float(v['limits.max_wheel_speed'])
        self._max_force = float(v['limits.max_force'])
        self._max_specific_force = float(v['limits.max_specific_force'])
        self._max_wheel_accel = float(v['limits.max_wheel_accel'])
        self._max_future = float(v['max_future'])
        self._resume_max = float(v['resume.max_wheel_motion'])
        self._speed_limit = float(v['speed_limit'])
        self._ramp_duration = float(v['fault.ramp_time'])
        self._fault_gain = float(v['fault.brake_gain'])
        self._accel_tau = float(v['accel_filter'])
        self._slope = SlopeEstimator(float(v['slope_filter']))
        self._odom_every = int(v['odom.decimation'])
        self._v_std = float(v['odom.speed_stddev'])
        self._disagreement_warn = float(v['odom.disagreement_warn'])
        self._plan_samples = int(v['plan.samples'])
        self._async_step = bool(v['async_step'])

    def _on_parameters(self, changed: dict[str, Any]) -> None:
        """After a validated change: the values anew; a Config parameter renews Config, Guidance, load estimate."""
        with self._lock:
            self._values = parameter_values(self, [s.name for s in self._specs])
            self._apply_node_values(self._values)
            config_names = {s.name for s in self._config_specs}
            if config_names & set(changed):
                old_period = self._config.guidance.period
                self._config = config_from_values(self._values)
                self._guidance = Guidance(self._config)
                self._terrain = self._guidance.terrain
                self._new_load()
                if self._route:
                    try:
                        self._guidance.set_route(self._route)
                    except PlanningError as err:  # e.g. guidance.max_route_length lowered below the route
                        self._route = ()
                        self.diagnostics.set('route', ERROR, f'route dropped after the parameter change: {err}')
                self._next_step = -math.inf
                if self._config.guidance.period != old_period:
                    self._timer.timer_period_ns = int(self._config.guidance.period * 1e9)
                    self._timer.reset()
            self._odom.configure(odometry_params(self._values, self._config), self._terrain)
            self._watchdog.timer_period_ns = int(watchdog_period(self._values) * 1e9)
        self.get_logger().info(f'parameters changed: {", ".join(sorted(changed))}')
