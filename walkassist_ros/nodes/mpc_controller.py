"""mpc_controller: the slope guidance (Section VI) and the torque law (13) as a ROS 2 node.

A thin shell over the library: :class:`~walkassist_ros.control.guidance.Guidance`
plans the gains every period, :func:`~walkassist_ros.control.law.torque_law` turns the
gains of the moment and the wheel speeds of each ``wheel_states`` message into a
``wheel_torque_cmd``, :func:`~walkassist_ros.control.slope.slope_from_specific_force`
gives the slope from the ``imu``.

Timing. The guidance steps fall on the node clock's grid ``k * guidance.period``
(simulated time works, the clock comes from /clock with use_sim_time). The step of a
slot runs with the first wheel-state sample stamped at or after the slot (so it sees the
state of the slot, as ``walkassist sim`` does, and a lock-step simulation stays
deterministic), right after that sample's torque command is published
(``step_after_command``), so that the step never delays a torque: the sample keeps the
previous gains and the next one gets the new. A timer every period on the node clock
publishes the diagnostics and runs the step itself when no wheel state came for more
than a period. A new route is stepped on the next sample. The torque callback is cheap:
odometry, one ``GainSchedule.gains(t)`` lookup and ``torque_law``.

Frames: ``odom`` and ``base_link`` with ``frame_prefix`` in front (so that two walkers share a TF
tree); with ``odom.publish_tf`` each odom message goes out as odom -> base_link on /tf too
(:mod:`walkassist_ros.nodes.odom_tf`).

Safety (every input is checked: finite, in range, fresh by the age of its stamp on the
node clock):

- force invalid or stale: the handles count as released (force 0 for the guidance):
  RELEASED braking with ``guidance.release_gain``, then the holding brake at standstill
  (the library's ``Guidance.step``); the step is re-run at once when the force goes bad.
- wheel states or imu stale/invalid: the active (gravity) torque ramps to zero over
  ``fault.ramp_time`` and the fixed gain ``fault.brake_gain`` brakes; the holding brake is
  requested at standstill (always while the wheel speeds are unknown, braking with the last
  valid speeds until the drive's holding brake locks).
- |v| above ``speed_limit``: the brake gain is raised to at least ``fault.brake_gain``.
- torques are limited to ``guidance.torque_limit``; ``torque_law``'s hold never lets the
  walker roll downhill at standstill.
- every fault goes to /diagnostics (level and reason); all recover by themselves when the
  inputs come back (the active torque ramps back in over ``fault.ramp_time``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import threading
from collections.abc import Sequence
from typing import Any

import rclpy
import rclpy.clock
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import InertiaStamped, PoseStamped, PoseWithCovarianceStamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.control.errors import PlanningError
from walkassist_ros.control.guidance import Action, GainSchedule, Guidance, GuidanceOutput, Measurement
from walkassist_ros.control.law import TorqueCommand, torque_law
from walkassist_ros.control.load import AnnouncedMass, LoadEstimator
from walkassist_ros.control.odometry import OdometryParams, WheelGyroOdometry, counts_resolution
from walkassist_ros.control.params import Config, Mode, RobotParams
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.progress import Level
from walkassist_ros.control.slope import SlopeEstimator
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import (
    check_finite,
    check_fresh,
    now_sec,
    quaternion_yaw,
    to_sec,
    to_time_msg,
    yaw_quaternion,
)
from walkassist_ros.nodes.diagnostics import ERROR, OK, STALE, WARN, Diagnostics, make_status
from walkassist_ros.nodes.odom_tf import OdomTfBroadcaster, make_odom_tf
from walkassist_ros.nodes.params import (
    ParamSpec,
    config_cross_check,
    config_from_values,
    config_param_specs,
    declare_parameters,
    install_validator,
    parameter_values,
)
from walkassist_ros.nodes.spin import run_node

__all__ = ['MpcController', 'NODE_SPECS', 'STEP_DELAY', 'main', 'wheel_to_body']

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

#: Wall time [s] from a slot sample to its asynchronous guidance step (``async_step``): the executor
#: first hands the torque command to its subscribers in this process (a drive node; ~0.4 ms through
#: the middleware here), the step runs after that and well before the next sample (5 ms). A replay
#: fires steady-clock timers when they are armed (its time is the bag's).
STEP_DELAY = 1e-3

_UNKNOWN_VARIANCE = 1e6  # roll and pitch are not estimated (REP 145 style "large variance")
#: Variance floor [m^2, rad^2] of the published pose (float rounding, the counts' last digit).
_ODOM_FLOOR = 1e-6
#: Wheel-speed change [rad/s] always plausible between samples (quantised speeds), beside limits.max_wheel_accel.
_SPEED_SLACK = 0.5
#: Actions whose brake engages the holding brake as soon as the walker stands.
_HOLD_AT_REST = frozenset({Action.GOAL, Action.RELEASED, Action.INVALID, Action.STALLED})
#: The wheel names wheel_states carries first (topics.WHEEL_NAMES), for the per-sample check.
_WHEEL_0, _WHEEL_1 = topics.WHEEL_NAMES[:2]
#: The progress monitor's levels as diagnostic levels.
_PROGRESS_LEVELS = {Level.OK: OK, Level.WARN: WARN, Level.ERROR: ERROR}


def wheel_to_body(w_r: float, w_l: float, robot: RobotParams) -> tuple[float, float]:
    """Speed v [m/s] and turn rate omega [rad/s] from wheel speeds [rad/s]: eq. (14) inverted.

    v = r (w_r + w_l) / 2, omega = r (w_r - w_l) / (2 b).
    """
    r, b = robot.wheel_radius, robot.half_track
    return 0.5 * r * (w_r + w_l), 0.5 * r * (w_r - w_l) / b


class MpcController(Node):
    """The guidance and torque-law node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare parameters (library Config + node-level), create topics, timers and the guidance."""
        super().__init__('mpc_controller', **kwargs)
        self._config_specs = config_param_specs()
        self._specs = [*self._config_specs, *NODE_SPECS]
        values = declare_parameters(self, self._specs)
        self._values = values
        self._config = config_from_values(values)
        self._lock = threading.Lock()
        self._apply_node_values(values)
        self._guidance = Guidance(self._config)
        self._terrain = self._guidance.terrain
        self._new_load()
        self._init_state(values)

        self.diagnostics = Diagnostics(self, hardware_id='walker')
        self._load_pose_file()
        self._validator = install_validator(self, self._specs, cross_check=config_cross_check(),
                                            on_change=self._on_parameters)
        self._init_outputs(values)
        self._init_inputs()
        for what in ('wheel_states', 'user_force', 'imu'):
            self.diagnostics.set(what, STALE, f'no {what} yet')
        self.diagnostics.set('route', WARN, 'no route yet (waypoints)')
        self.diagnostics.set('progress', OK, 'no route')
        self._report_pose()
        self._save_pose(clean=False)
        self.get_logger().info(f'mpc_controller up: {self._config.mode.value} mode, period '
                               f'{self._config.guidance.period} s')

    def _init_state(self, values: dict[str, Any]) -> None:
        """The controller's state at start: no route, the initial pose, no inputs yet."""
        self._route: tuple[Pose2D, ...] = ()
        self._odom = self._initial_odometry()
        self._output: GuidanceOutput | None = None
        self._schedule = GainSchedule(brake=self._config.guidance.release_gain)
        self._next_step = -math.inf
        self._last_step_t = -math.inf
        #: Node-clock time [s] of the period timer's first tick since the node started or the route changed.
        self._timer_since: float | None = None
        self._unpublished: GuidanceOutput | None = None
        self._due: Measurement | None = None
        self.last_command: TorqueCommand | None = None
        self._force = 0.0
        self._force_stamp: float | None = None
        self._force_ok = False
        self._force_reason = 'no user_force yet'
        self._alpha = self._map_slope(self._odom.y)
        self._imu_stamp: float | None = None
        self._fx_raw = math.nan  # the latest imu forward specific force [m/s^2] (for the load estimate)
        self._fx_lagged: float | None = None  # f_x through the v_dot estimate's filter [m/s^2]
        self._fx_t = -math.inf
        self._acc: float | None = None  # the latest finite difference of the speed [m/s^2] (None: none yet)
        self._imu_ok = False
        self._imu_reason = 'no imu yet'
        self._wheel_ok = False
        self._wheel_reason = 'no wheel_states yet'
        self._ramp = 1.0  # active-torque factor in [0, 1]
        self._ramp_time = -math.inf
        self._last_wheel_rx = -math.inf
        self._samples = 0
        self._fault_flag = False
        self._order_warned = False
        self._step_count = 0
        #: Whether the odometry pose is one to guide from (initial_pose.trusted, initialpose, a resume).
        self._pose_ok = bool(values['initial_pose.trusted'])
        self._pose_reason = 'pose unknown: waiting for initialpose'
        self._resume: dict[str, Any] | None = None
        self._hold_at_rest = False  # the current action asks for the holding brake once the walker stands
        self._held = False  # the last command asked for the holding brake
        self._errors = 0
        self._error_in_period = False
        self._odom_warned = False  # the odometry status is WARN (wheel/gyro disagreement)

    def _init_outputs(self, values: dict[str, Any]) -> None:
        """Publishers and the messages the 200 Hz outputs are filled into, and /tf if asked for."""
        self._torque_pub = self.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, topics.CONTROL_QOS)
        self._odom_pub = self.create_publisher(Odometry, topics.ODOM, topics.CONTROL_QOS)
        # the 200 Hz outputs are filled in place and published (publish serializes at once): building
        # a JointState or Odometry with its nested defaults costs more than the torque law
        self._frame_odom = topics.prefixed(str(values['frame_prefix']), topics.FRAME_ODOM)
        self._frame_base = topics.prefixed(str(values['frame_prefix']), topics.FRAME_BASE)
        self._cmd_msg = JointState()
        self._cmd_msg.header.frame_id = self._frame_base
        self._cmd_msg.name = list(topics.WHEEL_NAMES)
        self._plan_msg = Path()
        self._plan_msg.header.frame_id = self._frame_odom
        self._plan_poses: list[PoseStamped] = []
        self._odom_msg = Odometry()
        self._odom_msg.header.frame_id = self._frame_odom
        self._odom_msg.child_frame_id = self._frame_base
        self._odom_tf: OdomTfBroadcaster | None = None
        if values['odom.publish_tf']:
            self._odom_tf, why = make_odom_tf(self, self._frame_odom, self._frame_base)
            self.diagnostics.set('tf', OK if self._odom_tf is not None else WARN, why)
        self._plan_pub = self.create_publisher(Path, topics.PLAN, topics.CONTROL_QOS)
        self._status_pub = self.create_publisher(DiagnosticStatus, topics.GUIDANCE_STATUS, topics.CONTROL_QOS)
        self._load_pub = self.create_publisher(InertiaStamped, topics.LOAD, topics.CONTROL_QOS)
        self._load_msg = InertiaStamped()
        self._load_msg.header.frame_id = self._frame_base

    def _init_inputs(self) -> None:
        """Subscriptions and timers: the sensors in one callback group, the guidance in another."""
        sensors = MutuallyExclusiveCallbackGroup()
        guidance = MutuallyExclusiveCallbackGroup()
        # force and imu first: an executor that finds all three ready takes them in this order, so a
        # sample's torque uses the force and slope of the same instant
        guard = self._guarded
        self.create_subscription(WrenchStamped, topics.USER_FORCE, guard('user_force', self._on_force),
                                 topics.CONTROL_QOS, callback_group=sensors)
        self.create_subscription(Imu, topics.IMU, guard('imu', self._on_imu), topics.CONTROL_QOS,
                                 callback_group=sensors)
        self.create_subscription(JointState, topics.WHEEL_STATES, guard('wheel_states', self._on_wheel_states),
                                 topics.CONTROL_QOS, callback_group=sensors)
        self.create_subscription(Path, topics.WAYPOINTS, guard('waypoints', self._on_waypoints), topics.LATCHED_QOS,
                                 callback_group=guidance)
        # RViz's "2D Pose Estimate" publishes reliable; a volatile subscription matches it and the CLI
        self.create_subscription(PoseWithCovarianceStamped, topics.INITIAL_POSE,
                                 guard('initialpose', self._on_initial_pose), topics.CONTROL_QOS,
                                 callback_group=guidance)
        self._timer = self.create_timer(self._config.guidance.period, guard('period', self._on_period),
                                        callback_group=guidance)
        # the asynchronous step: a one-shot steady-clock timer of STEP_DELAY, armed (reset) when a slot is
        # due; a timer rather than a guard condition, because rclpy's EventsExecutor has no guard conditions
        self._step_timer = self.create_timer(STEP_DELAY, guard('step', self._on_step_due), callback_group=guidance,
                                             clock=rclpy.clock.Clock(clock_type=rclpy.clock.ClockType.STEADY_TIME))
        self._step_timer.cancel()
        self._watchdog = self.create_timer(self._watchdog_period(), guard('watchdog', self._on_watchdog),
                                           callback_group=sensors)

    # -- parameters --------------------------------------------------------------------------

    def _apply_node_values(self, v: dict[str, Any]) -> None:
        self._max_age_wheel = float(v['max_age.wheel_states'])
        self._max_age_force = float(v['max_age.user_force'])
        self._max_age_imu = float(v['max_age.imu'])
        self._max_wheel_speed = float(v['limits.max_wheel_speed'])
        self._max_force = float(v['limits.max_force'])
        self._max_specific_force = float(v['limits.max_specific_force'])
        self._max_wheel_accel = float(v['limits.max_wheel_accel'])
        self._max_future = float(v['max_future'])
        self._pose_file = self._resolve_pose_file(str(v['pose_file']))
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

    def _new_load(self) -> None:
        """A load estimator for the current Config (control/load.py), at the model's mass."""
        robot = self._config.robot
        self._load = LoadEstimator(self._config.load, robot)
        self._announced = AnnouncedMass(robot.mass, 0.5 * self._config.guidance.period)
        #: The robot of law (13) and the guidance step: the model with the applied mass.
        self._robot = robot
        self._load_level: bytes | None = None

    def _load_sample(self, stamp: float, msg: JointState) -> None:
        """One sample of the load estimate, eq. (L1): push, imu f_x, applied torques, speed, at the wheel-state rate.

        The torques are the drives' reported efforts (wheel_states.effort, what they apply after the
        governor) when finite, else the last command; a missing or stale force or imu, a hold and a
        standing walker give no sample (the estimate is kept).
        """
        if not self._config.load.enabled:
            return
        effort = msg.effort[:2] if len(msg.effort) >= 2 else ()
        if len(effort) == 2 and math.isfinite(effort[0]) and math.isfinite(effort[1]):
            tau_r, tau_l = float(effort[0]), float(effort[1])
        elif self.last_command is not None:
            tau_r, tau_l = self.last_command.tau_r, self.last_command.tau_l
        else:
            tau_r = tau_l = math.nan
        force = self._force if self._force_ok else math.nan
        fx = self._fx_raw if self._imu_ok else math.nan
        self._load.add(stamp, force, fx, tau_r, tau_l, self._odom.v, held=self._held)

    def _step_mass(self, t: float) -> float:
        """At a guidance step at t [s]: apply the mass announced at the last step, announce the estimate now."""
        mass = self._announced.step(t, self._load.used())
        self._robot = self._guidance.robot_with(mass)
        msg = self._load_msg
        msg.header.stamp = to_time_msg(max(t, 0.0))
        msg.inertia.m = float(self._announced.announced)
        self._load_pub.publish(msg)
        self._report_load()
        return mass

    def _report_load(self) -> None:
        """The estimate on /diagnostics (``load``): WARN at the upper bound (the load may exceed load.max_payload)."""
        st = self._load.status()
        values = {'mass_estimate': st.mass, 'mass_used': st.used, 'mass_applied': self._robot.mass,
                  'mass_announced': self._announced.announced, 'stddev': st.stddev, 'updates': st.updates,
                  'windows': st.windows, 'rejected': st.rejected, 'resets': self._load.resets,
                  'model_mass': self._config.robot.mass, 'enabled': self._config.load.enabled}
        at_bound = self._config.load.enabled and st.mass >= self._load.high
        level = WARN if at_bound else OK
        if level != self._load_level or self._step_count % 4 == 0:
            text = (f'load estimate at its bound {self._load.high:g} kg (robot.mass + load.max_payload): the '
                    'walker may carry more' if at_bound else
                    f'load estimate {st.mass:.1f} kg (model {self._config.robot.mass:g} kg)')
            self.diagnostics.set('load', level, text, values)
            self._load_level = level

    def _resolve_pose_file(self, value: str) -> str:
        if value != 'auto':
            return os.path.expanduser(value)
        home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
        name = self.get_fully_qualified_name().strip('/').replace('/', '_')
        folder = os.path.join(home, 'walkassist')
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError:
            return ''  # reported when writing fails; the node still runs (without resume)
        return os.path.join(folder, f'{name}.pose.json')

    def _initial_odometry(self) -> WheelGyroOdometry:
        v = self._values
        x, y, th = float(v['initial_pose.x']), float(v['initial_pose.y']), float(v['initial_pose.theta'])
        return WheelGyroOdometry(self._odometry_params(), self._terrain, x, y, th)

    def _odometry_params(self) -> OdometryParams:
        """The odometry's parameters from odom.*, the robot geometry and the input limits."""
        v, robot = self._values, self._config.robot
        return OdometryParams(
            robot.wheel_radius, robot.half_track, position_noise=float(v['odom.position_noise']),
            heading_noise=float(v['odom.heading_noise']), track_stddev=float(v['odom.track_stddev']),
            resolution=counts_resolution(int(v['odom.encoder_counts'])),
            position_tolerance=float(v['odom.position_tolerance']), max_gap=10.0 * self._max_age_wheel,
            stamp_slack=self._max_age_wheel,
            max_wheel_speed=self._max_wheel_speed, use_gyro=bool(v['odom.gyro']),
            gyro_noise=float(v['odom.gyro_noise']), gyro_bias_stddev=float(v['odom.gyro_bias_stddev']),
            gyro_bias_walk=float(v['odom.gyro_bias_walk']), gyro_max_age=self._max_age_imu,
            standstill_speed=self._config.guidance.standstill_speed / robot.wheel_radius,
            disagreement_window=float(v['odom.disagreement_window']), accel_filter=self._accel_tau,
            turn_rate_stddev=float(v['odom.turn_rate_stddev']),
            wheel_radius_stddev=float(v['odom.wheel_radius_std']), half_track_stddev=float(v['odom.half_track_std']))

    def _watchdog_period(self) -> float:
        return max(1e-3, min(self._max_age_wheel, self._max_age_imu, self._max_age_force) / 2.0)

    def _on_parameters(self, changed: dict[str, Any]) -> None:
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
            self._odom.configure(self._odometry_params(), self._terrain)
            self._watchdog.timer_period_ns = int(self._watchdog_period() * 1e9)
        self.get_logger().info(f'parameters changed: {", ".join(sorted(changed))}')

    @property
    def config(self) -> Config:
        """The library Config the node runs with."""
        return self._config

    @property
    def guidance(self) -> Guidance:
        """The library guidance object (read-only use: tests, the graph runner)."""
        return self._guidance

    @property
    def last_output(self) -> GuidanceOutput | None:
        """The latest guidance step's output."""
        return self._output

    @property
    def pose(self) -> tuple[float, float, float]:
        """Odometry x, y [m], theta [rad]."""
        o = self._odom
        return o.x, o.y, o.theta

    # -- faults of our own: every callback guarded ------------------------------------------------

    def _guarded(self, what: str, callback: Any) -> Any:
        """``callback`` wrapped so that an exception gives the safe state and a diagnostic, not a dead node."""
        @functools.wraps(callback)
        def run(*args: Any) -> None:
            try:
                callback(*args)
            except Exception as err:  # noqa: BLE001 - the node must go on, whatever the bug
                self._internal_error(what, err)
        return run

    def _internal_error(self, what: str, err: Exception) -> None:
        """Safe state after a failed callback: brake with the fault gain and hold until the next good step."""
        self._errors += 1
        self._error_in_period = True
        self.get_logger().debug(f'{what} callback failed: {err!r}')
        self.diagnostics.set('internal', ERROR, f'{what} callback failed ({type(err).__name__}): brake and hold '
                                                'until the next good guidance step',
                             {'error': str(err)[:200], 'errors': self._errors})
        try:
            with self._lock:
                self._schedule = GainSchedule(brake=self._fault_gain, hold=True)
                self._hold_at_rest = True
                now = now_sec(self)
                self._command(now, to_time_msg(max(now, 0.0)), self._odom.wheel_speeds, fault=True)
        except Exception as again:  # noqa: BLE001 - nothing more to do here; the drives' timeouts hold
            self.get_logger().debug(f'safe command failed too: {again!r}')

    # -- the pose: trusted or unknown -------------------------------------------------------------

    def _report_pose(self) -> None:
        if self._pose_ok:
            self.diagnostics.set('pose', OK, 'pose known')
        else:
            self.diagnostics.set('pose', ERROR, f'{self._pose_reason}: no guidance, brake and hold')

    def _load_pose_file(self) -> None:
        """After an unclean stop (the file says so, or cannot be read), the pose must be resumed or given."""
        path = self._pose_file
        if not path or not os.path.exists(path):
            return
        try:
            with open(path, encoding='utf-8') as f:
                data = json.load(f)
            if data.get('clean') is True:
                return  # a clean stop: a new session starts where initial_pose.* says
            record = {k: float(data[k]) for k in ('x', 'y', 'theta')}
            positions = [float(v) for v in data['positions']]
            if len(positions) != 2 or not all(map(math.isfinite, (*record.values(), *positions))):
                raise ValueError('pose or positions not finite')
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
            self._pose_ok = False
            self._pose_reason = f'pose file {path} unreadable after a stop ({type(err).__name__})'
            return
        self._resume = {**record, 'positions': positions}
        self._pose_ok = False
        self._pose_reason = 'resuming after an unclean stop: checking the saved pose against the wheel positions'

    def _save_pose(self, *, clean: bool) -> None:
        """Keep the pose and the wheel positions in ``pose_file`` (atomically); ``clean`` at a normal stop."""
        if not self._pose_file or not self._pose_ok:
            return
        o = self._odom
        data = {'x': o.x, 'y': o.y, 'theta': o.theta, 'positions': list(o.positions), 'clean': clean,
                'stamp': o.stamp if math.isfinite(o.stamp) else None}
        tmp = f'{self._pose_file}.tmp'
        try:
            with open(tmp, 'w', encoding='utf-8') as f:
                json.dump(data, f)
            os.replace(tmp, self._pose_file)
        except OSError as err:
            self.diagnostics.set('pose_file', WARN, f'cannot write the pose file ({type(err).__name__})',
                                 {'file': self._pose_file, 'error': str(err)})

    def _try_resume(self, positions: tuple[float, float]) -> None:
        """Dead-reckon the wheel turns since the saved pose (an arc); too much motion: the pose stays unknown."""
        rec, self._resume = self._resume, None
        assert rec is not None
        d_r, d_l = positions[0] - rec['positions'][0], positions[1] - rec['positions'][1]
        if not (math.isfinite(d_r) and math.isfinite(d_l)) or max(abs(d_r), abs(d_l)) > self._resume_max:
            self._pose_reason = (f'pose unknown: the wheels turned beyond {self._resume_max:.3g} rad since the saved '
                                 'pose; waiting for initialpose')
            self._report_pose()
            return
        r, b = self._config.robot.wheel_radius, self._config.robot.half_track
        ds, dth = 0.5 * r * (d_r + d_l), 0.5 * r * (d_r - d_l) / b
        th_mid = rec['theta'] + 0.5 * dth
        self._set_pose(rec['x'] + ds * math.cos(th_mid), rec['y'] + ds * math.sin(th_mid), rec['theta'] + dth)
        self.diagnostics.set('pose', OK, 'resumed from the pose file after an unclean stop',
                             {'x': self._odom.x, 'y': self._odom.y, 'theta': self._odom.theta})

    def _set_pose(self, x: float, y: float, theta: float) -> None:
        self._odom.reset_pose(x, y, theta)
        self._guidance.reset_progress()  # a new pose: the progress monitor starts over (ends a stop)
        self._pose_ok = True
        self._next_step = -math.inf  # guide from the new pose at the next sample

    def _on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        frame = msg.header.frame_id.lstrip('/')
        reason = None
        if frame not in ('', self._frame_odom):
            reason = f'initialpose in frame {frame!r}: only {self._frame_odom!r} (or empty) is accepted'
        elif check_finite('initialpose', (p.x, p.y, q.x, q.y, q.z, q.w)) is not None:
            reason = 'initialpose not finite'
        elif max(abs(p.x), abs(p.y)) > 1e4 or abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1.0) > 1e-3:
            reason = 'initialpose out of range (|x|, |y| <= 1e4 m, unit quaternion)'
        if reason is not None:
            self.diagnostics.set('initialpose', WARN, f'refused: {reason}')
            return
        with self._lock:
            self._resume = None
            self._set_pose(p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w))
            self._save_pose(clean=False)
        self.diagnostics.set('initialpose', OK, 'pose set from initialpose',
                             {'x': p.x, 'y': p.y, 'theta': self._odom.theta})
        self._report_pose()

    def destroy_node(self) -> None:
        """Mark the pose file clean (a normal stop), then destroy the node."""
        try:
            self._save_pose(clean=True)
        finally:
            super().destroy_node()

    # -- inputs -----------------------------------------------------------------------------------

    def _map_slope(self, y: float) -> float:
        return math.atan(self._terrain.eval_scalar(y)[1])

    def _on_force(self, msg: WrenchStamped) -> None:
        force = msg.wrench.force
        f = force.x
        now = now_sec(self)
        header_stamp = msg.header.stamp
        stamp = to_sec(header_stamp)
        age = now - stamp
        reason = None
        if not (math.isfinite(f) and math.isfinite(force.y) and math.isfinite(force.z) and abs(f) <= self._max_force
                and (header_stamp.sec != 0 or header_stamp.nanosec != 0)
                and -self._max_future <= age <= self._max_age_force):
            # a bad sample: the generic checks give its reason
            reason = check_finite('user_force', (f, force.y, force.z))
            if reason is None and abs(f) > self._max_force:
                reason = f'user_force: beyond +-{self._max_force:.6g} N'
            if reason is None:
                reason = check_fresh('user_force', header_stamp, now, self._max_age_force, self._max_future)
        with self._lock:
            if reason is None:
                self._force = f
                self._force_stamp = stamp
            self._set_force_state(reason is None, reason or 'ok')

    def _set_force_state(self, ok: bool, reason: str) -> None:
        """Track the force validity; on a change to bad, re-step at once so braking starts now."""
        was = self._force_ok
        self._force_ok, self._force_reason = ok, reason
        if was != ok:
            self._next_step = -math.inf  # the next sample re-runs the step: released now / pushing again
        if ok:
            if not was:
                self.diagnostics.set('user_force', OK, 'fresh')
        else:
            self.diagnostics.set('user_force', ERROR, f'{reason}: handles treated as released')

    def _on_imu(self, msg: Imu) -> None:
        a = msg.linear_acceleration
        fx, fy, fz = a.x, a.y, a.z
        now = now_sec(self)
        header_stamp = msg.header.stamp
        stamp = to_sec(header_stamp)
        reason = check_finite('imu', (fx, fy, fz))
        if reason is None:
            mag = math.sqrt(fx * fx + fy * fy + fz * fz)
            if mag > self._max_specific_force or fz <= 0.0:
                reason = (f'imu: specific force out of range (magnitude above {self._max_specific_force:.3g} m/s^2 '
                          'or not upwards)')
        if reason is None:
            age = now - stamp
            if (header_stamp.sec == 0 and header_stamp.nanosec == 0) or not (
                    -self._max_future <= age <= self._max_age_imu):
                reason = check_fresh('imu', header_stamp, now, self._max_age_imu, self._max_future)
        with self._lock:
            if reason is None:
                if not self._imu_ok:
                    self._slope.reset()
                    self._fx_lagged = None
                self._update_slope(stamp, fx, fy, fz, self._acc)
                self._fx_raw = fx
                self._imu_stamp = stamp
                if msg.angular_velocity_covariance[0] != -1.0:  # -1: no gyro (REP 145)
                    self._odom.add_gyro(self._imu_stamp, msg.angular_velocity.z)
                if not self._imu_ok:
                    self.diagnostics.set('imu', OK, 'fresh')
                self._imu_ok, self._imu_reason = True, 'ok'
            else:
                self._set_imu_bad(reason)

    def _update_slope(self, t: float, fx: float, fy: float, fz: float, acc: float | None) -> None:
        """An imu reading at t [s] (specific force [m/s^2]) into the slope estimate, with the freshest v_dot.

        The accelerometer reads the walker's own acceleration at once, the v_dot estimate
        (finite differences of the wheel speeds through a first-order filter of accel_filter)
        with the filter's lag: f_x goes through the same filter, so that the two cancel in
        f_x - v_dot (else the start of a push reads as a slope and gravity compensation pushes).
        Until the wheel speeds give a finite difference ``acc`` [m/s^2] (None) the slope is the
        terrain map's. The estimate (re)starts at the first reading with one: from the raw
        reading and ``acc`` when the walker moves; from the map when it stands, the part of f_x
        that the map does not explain seeding v_dot (a push that has just begun shows in the
        accelerometer before the wheel speeds show it); the filters then converge on the measurement.
        """
        o = self._odom
        if acc is None:
            self._alpha = self._map_slope(o.y)
            return
        if self._fx_lagged is None or not t > self._fx_t:
            self._fx_lagged, self._fx_t = fx, t
            self._slope.reset()
            standing = abs(o.v) < self._config.guidance.standstill_speed
            o.v_dot = fx - self._config.robot.gravity * math.sin(o.theta) * math.sin(self._map_slope(o.y)) \
                if standing else acc
            self._alpha = self._slope.update(t, fx, fy, fz, o.theta, o.v_dot, o.v, o.omega)
            return
        dt = t - self._fx_t
        self._fx_lagged += (dt / (self._accel_tau + dt) if self._accel_tau > 0 else 1.0) * (fx - self._fx_lagged)
        self._fx_t = t
        self._alpha = self._slope.update(t, self._fx_lagged, fy, fz, o.theta, o.v_dot, o.v, o.omega)

    def _set_imu_bad(self, reason: str) -> None:
        self._imu_ok, self._imu_reason = False, reason
        self.diagnostics.set('imu', ERROR, f'{reason}: active torque ramps out, fixed brake gain')

    def _on_waypoints(self, msg: Path) -> None:
        route = []
        for pose in msg.poses:
            p, q = pose.pose.position, pose.pose.orientation
            route.append(Pose2D(p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w)))
        with self._lock:
            try:
                self._guidance.set_route(route)
            except PlanningError as err:
                self.diagnostics.set('route', ERROR, f'route refused: {err}')
                return
            self._route = tuple(route)
            self._next_step = -math.inf
            self._timer_since = None  # the period timer counts its 1.5 periods from its next tick
        if route:
            self.diagnostics.set('route', OK, f'{len(route)} waypoints, goal ({route[-1].x:.3f}, {route[-1].y:.3f}, '
                                              f'{route[-1].theta:.3f})')
        else:
            self.diagnostics.set('route', WARN, 'empty route: idle')

    # -- the fast path: wheel states -> torque ----------------------------------------------------

    def _on_wheel_states(self, msg: JointState) -> None:
        now = now_sec(self)
        header_stamp = msg.header.stamp
        stamp = to_sec(header_stamp)
        reason = self._check_wheels(msg, now, stamp)
        with self._lock:
            self._last_wheel_rx = now
            o = self._odom
            if reason is None and stamp <= o.stamp:
                # delayed / reordered sample: no odometry update, answer with the current (newest) state
                self.diagnostics.set('wheel_order', WARN, 'sample not newer than the last one: dropped',
                                     {'stamp': stamp, 'last': o.stamp})
                self._order_warned = True
                self._command(o.stamp, header_stamp, o.wheel_speeds, fault=not self._imu_ok)
                return
            if reason is None:
                velocity = msg.velocity
                w_r, w_l = velocity[0], velocity[1]
                reason = self._implausible(w_r, w_l, stamp)
            if reason is not None:
                # refused: never decides a torque; the fault brake acts on the last valid speeds
                self._wheel_fault(reason, now)
                self._command(now, header_stamp, o.wheel_speeds, fault=True)
                return
            position = msg.position
            positions = (position[0], position[1]) if len(position) >= 2 else None
            if self._resume is not None and positions is not None:
                self._try_resume(positions)
            v_prev, t_prev = o.v, o.stamp
            o.update(stamp, positions, (w_r, w_l))
            dt = stamp - t_prev
            known = math.isfinite(dt) and 0.0 < dt <= 10.0 * self._max_age_wheel
            self._acc = (o.v - v_prev) / dt if known else None
            self._load_sample(stamp, msg)
            if not self._wheel_ok:
                self._wheel_ok, self._wheel_reason = True, 'ok'
                self.diagnostics.set('wheel_states', OK, 'fresh')
            if self._order_warned:
                self._order_warned = False
                self.diagnostics.set('wheel_order', OK, 'in order again')
            self._check_force_age(now)
            self._check_imu_age(now)
            due = stamp >= self._next_step - 1e-9
            if due and not self._async_step:
                self._step(stamp)
            self._command(stamp, header_stamp, (w_r, w_l), fault=not self._imu_ok)
            if due and self._async_step:
                # off the latency path: snapshot the slot's measurement, step in the guidance callback
                self._due = self._measurement(stamp, mass=False)
                self._next_step = self._slot_after(stamp)
                self._step_timer.reset()
            self._samples += 1
            if self._samples % self._odom_every == 0:
                self._publish_odom(header_stamp)
            if self._unpublished is not None:
                self._flush_step()

    def _check_wheels(self, msg: JointState, now: float, stamp: float) -> str | None:
        """None if the sample is usable (two wheels, finite, in range, fresh at ``now`` [s]), else why.

        ``stamp`` [s] is the header stamp's ``to_sec``. A good sample passes the plain
        comparisons below; anything else gets its reason from the generic checks.
        """
        velocity = msg.velocity
        if len(velocity) < 2:
            return f'wheel_states: {len(velocity)} velocities, need 2 ({", ".join(topics.WHEEL_NAMES)})'
        names = msg.name
        if names and (len(names) < 2 or names[0] != _WHEEL_0 or names[1] != _WHEEL_1):
            return f'wheel_states: names {list(names)}, expected {list(topics.WHEEL_NAMES)}'
        w_r, w_l = velocity[0], velocity[1]
        position = msg.position
        header_stamp = msg.header.stamp
        age = now - stamp
        if (math.isfinite(w_r) and math.isfinite(w_l)
                and (len(position) < 2 or (math.isfinite(position[0]) and math.isfinite(position[1])))
                and abs(w_r) <= self._max_wheel_speed and abs(w_l) <= self._max_wheel_speed
                and (header_stamp.sec != 0 or header_stamp.nanosec != 0)
                and -self._max_future <= age <= self._max_age_wheel):
            return None
        reason = check_finite('wheel_states velocity', velocity[:2])
        if reason is None and len(position) >= 2:
            reason = check_finite('wheel_states position', position[:2])
        if reason is None:
            fastest = max(abs(w_r), abs(w_l))
            if fastest > self._max_wheel_speed:
                reason = f'wheel_states: wheel speed beyond {self._max_wheel_speed:.6g} rad/s'
        if reason is None:
            reason = check_fresh('wheel_states', header_stamp, now, self._max_age_wheel, self._max_future)
        return reason

    def _implausible(self, w_r: float, w_l: float, stamp: float) -> str | None:
        """A speed change faster than limits.max_wheel_accel since the last accepted sample, or None."""
        o = self._odom
        dt = stamp - o.stamp
        if not math.isfinite(dt) or dt <= 0.0:
            return None
        last = o.wheel_speeds
        jump = max(abs(w_r - last[0]), abs(w_l - last[1]))
        if jump > self._max_wheel_accel * dt + _SPEED_SLACK:
            return f'wheel_states: implausible speed change (faster than {self._max_wheel_accel:.6g} rad/s^2)'
        return None

    def _wheel_fault(self, reason: str, now: float) -> None:
        if self._wheel_ok or self._wheel_reason != reason:
            self.diagnostics.set('wheel_states', ERROR, f'{reason}: active torque ramps out, fixed brake gain, hold')
        self._wheel_ok, self._wheel_reason = False, reason

    def _check_force_age(self, now: float) -> None:
        if self._force_ok and self._force_stamp is not None and now - self._force_stamp > self._max_age_force:
            self._set_force_state(False, f'user_force: stale (older than {self._max_age_force:.3f} s)')

    def _check_imu_age(self, now: float) -> None:
        if self._imu_ok and self._imu_stamp is not None and now - self._imu_stamp > self._max_age_imu:
            self._set_imu_bad(f'imu: stale (older than {self._max_age_imu:.3f} s)')

    def _report_odometry(self) -> None:
        """The wheel/gyro agreement on /diagnostics (``odometry``): WARN beyond odom.disagreement_warn."""
        d = self._odom.disagreement()
        values = {'disagreement': d.rate, 'disagreement_expected': d.expected, 'turn_ratio': d.ratio,
                  'gyro': d.gyro, 'gyro_bias': d.bias, 'gyro_bias_stddev': d.bias_stddev, 'position_jumps': d.jumps,
                  'speed_intervals': d.speed_intervals,
                  'heading_stddev': math.sqrt(max(float(self._odom.P[2, 2]), 0.0))}
        # hysteresis: WARN beyond odom.disagreement_warn, OK again below half of it
        limit = self._disagreement_warn * (0.5 if self._odom_warned else 1.0)
        self._odom_warned = d.gyro and abs(d.rate) > limit
        if not d.gyro:
            self.diagnostics.set('odometry', OK, 'wheels only (no gyro)', values)
        elif self._odom_warned:
            self.diagnostics.set('odometry', WARN, 'wheels and gyro disagree (wheel slip, or a wrong half track '
                                 'or wheel radius): heading from the gyro', values)
        else:
            self.diagnostics.set('odometry', OK, 'wheels and gyro agree', values)

    def _measurement(self, t: float, *, mass: bool = True) -> Measurement:
        """The guidance's measurement of the slot at ``t`` [s]; ``mass``: with the mass step (else None, for later)."""
        o = self._odom
        force = self._force if self._force_ok else 0.0
        alpha = self._alpha if self._imu_ok else self._map_slope(o.y)
        return Measurement(t, o.x, o.y, o.theta, o.v, o.omega, force, alpha, o.z, self._step_mass(t) if mass else None)

    def _slot_after(self, t: float) -> float:
        period = self._config.guidance.period
        return (math.floor(t / period + 1e-9) + 1) * period

    def _step(self, t: float) -> None:
        """One guidance step for the slot at ``t`` [s] (node clock), inline; schedules the next slot."""
        self._apply_step(self._guide(self._guidance, self._measurement(t)))
        self._next_step = self._slot_after(t)

    def _guide(self, guidance: Guidance, m: Measurement) -> GuidanceOutput:
        """The guidance step, or brake-and-hold while the pose is unknown (no guidance from a guessed pose)."""
        if not self._pose_ok:
            g = self._config.guidance
            standing = abs(m.v) < g.standstill_speed
            return GuidanceOutput(m.t, Action.INVALID, GainSchedule(brake=g.hold_gain, hold=standing),
                                  guidance.index, message=self._pose_reason)
        return guidance.step(m)

    def _apply_step(self, out: GuidanceOutput) -> None:
        self._output = out
        self._schedule = out.schedule
        self._hold_at_rest = out.action in _HOLD_AT_REST
        self._last_step_t = out.t if math.isfinite(out.t) else self._last_step_t
        self._step_count += 1
        self._unpublished = out  # status and plan go out after the torque command

    def _on_step_due(self) -> None:
        """Guidance callback (one-shot timer): the step of the snapshot taken at the slot sample."""
        self._step_timer.cancel()
        with self._lock:
            m, self._due = self._due, None
            guidance = self._guidance
            if m is None:
                return
            # the mass step (announce the estimate, apply the last one) here rather than on the sample's
            # path; the step runs before the next sample (unless it is late), so the estimate is the slot's
            m = dataclasses.replace(m, mass=self._step_mass(m.t))
        out = self._guide(guidance, m)  # outside the lock: the sensor callbacks go on meanwhile
        with self._lock:
            if guidance is self._guidance:
                self._apply_step(out)
            self._flush_step()

    def _flush_step(self) -> None:
        out, self._unpublished = self._unpublished, None
        if out is not None:
            self._publish_step(out)

    def _update_ramp(self, now: float, fault: bool) -> float:
        """Active-torque factor: ramps to 0 on a fault and back to 1, each over fault.ramp_time [s]."""
        dt = now - self._ramp_time if math.isfinite(self._ramp_time) else 0.0
        self._ramp_time = now
        rate = math.inf if self._ramp_duration <= 0 else max(dt, 0.0) / self._ramp_duration
        if fault:
            self._ramp = max(0.0, self._ramp - rate)
        else:
            self._ramp = min(1.0, self._ramp + rate)
        return self._ramp

    def _command(self, t: float, stamp_msg: Any, speeds: Sequence[float], *, fault: bool) -> TorqueCommand:
        """torque_law with the gains at ``t`` and publish wheel_torque_cmd (stamped like the sample)."""
        g = self._config.guidance
        o = self._odom
        v = o.v
        faulted = fault or not self._wheel_ok
        ramp = self._update_ramp(t, faulted)
        standing = abs(v) < g.standstill_speed
        if faulted:
            k_r = k_l = self._fault_gain
            hold = (not self._wheel_ok) or standing
        else:
            schedule = self._schedule
            k_r, k_l = schedule.gains(t)
            hold = schedule.hold or (self._hold_at_rest and standing)
        if not hold and self._held and ramp < 1.0 and standing and self._config.mode is Mode.ACTIVE:
            hold = True  # the gravity compensation is not back yet: the brake lets go only once it is
        if abs(v) > self._speed_limit:
            k_r, k_l = max(k_r, self._fault_gain), max(k_l, self._fault_gain)
            if not self._fault_flag:
                self.diagnostics.set('speed', WARN, f'speed {v:.3f} m/s above the limit {self._speed_limit:.3f} '
                                                    'm/s: braking')
                self._fault_flag = True
        elif self._fault_flag:
            self.diagnostics.set('speed', OK, 'within the limit')
            self._fault_flag = False
        alpha = self._alpha if self._imu_ok else self._map_slope(o.y)
        # the ramp scales the active torque (1/2) m g r sin(theta) sin(alpha) through sin(alpha)
        sin_eff = ramp * math.sin(alpha)
        sin_eff = sin_eff if sin_eff < 1.0 else 1.0  # max(-1, min(1, .)), NaN to 1 as min() does
        alpha_eff = math.asin(sin_eff if sin_eff > -1.0 else -1.0)
        cmd = torque_law(k_r, k_l, speeds[0], speeds[1], o.theta, alpha_eff, self._robot,
                         self._config.mode, torque_limit=g.torque_limit, hold=hold, hold_gain=g.hold_gain)
        tau_r, tau_l = cmd.tau_r, cmd.tau_l
        if not (math.isfinite(tau_r) and math.isfinite(tau_l)):
            # a bug or an input no check caught: never a non-finite torque, brake and hold instead
            self.diagnostics.set('command', ERROR, 'non-finite torque computed: zero torque and hold instead',
                                 {'gains': f'{k_r!r}, {k_l!r}'})
            self._schedule = GainSchedule(brake=self._fault_gain, hold=True)
            cmd = TorqueCommand(0.0, 0.0, True)
            tau_r = tau_l = 0.0
        msg = self._cmd_msg
        msg.header.stamp = stamp_msg
        msg.effort = (tau_r, tau_l)
        msg.position = (float(o.positions[0]), float(o.positions[1])) if cmd.hold else ()
        self._torque_pub.publish(msg)
        self.last_command = cmd
        self._held = cmd.hold
        return cmd

    # -- timers -----------------------------------------------------------------------------------

    def _on_watchdog(self) -> None:
        """Sensor silence: no wheel_states / imu / force within their max age -> safe command."""
        now = now_sec(self)
        with self._lock:
            self._check_force_age(now)
            self._check_imu_age(now)
            silent = now - self._last_wheel_rx
            age = now - self._odom.stamp
            if self._samples and age > self._max_age_wheel and silent > self._max_age_wheel:
                self._wheel_fault(f'wheel_states: stale (older than {self._max_age_wheel:.3f} s)', now)
                self._command(now, to_time_msg(max(now, 0.0)), self._odom.wheel_speeds, fault=True)

    def _on_period(self) -> None:
        """Every period: run the step if no sample did; publish status and diagnostics."""
        now = now_sec(self)
        with self._lock:
            # no sample stepped for 1.5 periods: step here. Counted from the timer's own first tick on
            # this route, never at once: at a slot instant the timer and that instant's first sample
            # race (on simulated time they share the instant), and the outcome must not depend on it
            if self._timer_since is None:
                self._timer_since = now
            if now - max(self._last_step_t, self._timer_since) > 1.5 * self._config.guidance.period:
                self._step(now)
            self._flush_step()
            self._save_pose(clean=False)
            self._report_odometry()
        if not self._error_in_period and self.diagnostics.level('internal') == ERROR:
            self.diagnostics.set('internal', OK, 'no callback failed for a period', {'errors': self._errors})
        self._error_in_period = False
        self.diagnostics.publish()

    # -- outputs ---------------------------------------------------------------------------------

    def _publish_step(self, out: GuidanceOutput) -> None:
        k_r, k_l = out.schedule.gains(out.t) if math.isfinite(out.t) else (math.nan, math.nan)
        level = OK
        if out.action in (Action.RELEASED, Action.INVALID):
            level = WARN
        values = {
            'action': out.action.value, 'K_r': k_r, 'K_l': k_l, 'p': out.p, 'a': out.a, 'n': out.n,
            'planner': out.planner, 'waypoint': out.waypoint_index, 'goal_reached': out.goal_reached,
            'mode': self._config.mode.value, 't_f': out.t_f, 't': out.t,
            't_ns': round(out.t * 1e9) if math.isfinite(out.t) else -1,  # full precision (integer ns)
            'arrival_time': out.arrival_time if out.arrival_time is not None else math.nan,
            'hold': out.hold, 'saturated': out.saturated,
            'mass': self._robot.mass, 'mass_estimate': self._load.mass,
        }
        overrun = bool(getattr(out, 'overrun', False))
        if overrun:
            level = WARN
            values['overrun'] = True
        message = out.message or out.action.value
        verdict = out.progress
        if verdict is not None:
            # the progress monitor's verdict: its level and message lead the status when it is not OK
            values.update({'progress': verdict.reason, 'progress_since': verdict.since})
            if verdict.level is not Level.OK:
                level = max(level, _PROGRESS_LEVELS[verdict.level])
                message = verdict.message
            self.diagnostics.set('progress', _PROGRESS_LEVELS[verdict.level], verdict.message,
                                 {**verdict.values, 'since': verdict.since, 't': verdict.t})
        status = make_status(f'{self.get_name()}: guidance', level, message, values)
        self._status_pub.publish(status)
        self.diagnostics.set('guidance', level, 'step cut short: over its time budget' if overrun
                             else out.action.value,
                             {'action': out.action.value, 'waypoint': out.waypoint_index, 'message': out.message})
        if out.schedule.pieces:
            self._publish_plan(out)

    def _publish_plan(self, out: GuidanceOutput) -> None:
        pred = out.predicted(self._plan_samples)
        path = self._plan_msg  # filled in place, as the 200 Hz outputs (publish serializes at once)
        path.header.stamp = to_time_msg(max(out.t, 0.0))
        poses = self._plan_poses
        n = len(pred['t'])
        while len(poses) < n:
            ps = PoseStamped()
            ps.header.frame_id = self._frame_odom
            poses.append(ps)
        rows = [row for row in zip(pred['t'].tolist(), pred['x'].tolist(), pred['y'].tolist(),
                                   pred['theta'].tolist()) if all(map(math.isfinite, row))]
        n = len(rows)  # a non-finite prediction is left out, never published
        for ps, (t, x, y, th) in zip(poses, rows):
            ns = round(max(t, 0.0) * 1e9)
            ps.header.stamp.sec, ps.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            pos, q = ps.pose.position, ps.pose.orientation
            pos.x, pos.y, pos.z = x, y, float(self._terrain.eval_scalar(y)[0])
            q.x, q.y, q.z, q.w = yaw_quaternion(th)
        path.poses = poses[:n]
        self._plan_pub.publish(path)

    def _publish_odom(self, stamp_msg: Any) -> None:
        o = self._odom
        msg = self._odom_msg
        msg.header.stamp = stamp_msg
        p = msg.pose.pose
        p.position.x, p.position.y, p.position.z = o.x, o.y, o.z
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = yaw_quaternion(o.theta)
        p3 = o.pose_covariance().tolist()  # x, y, yaw of the fused estimate (control/odometry.py, O8)
        z1 = self._terrain.eval_scalar(o.y)[1]
        cov = [0.0] * 36
        for i, row in enumerate((0, 1, 5)):
            p3_i = p3[i]
            for j, col in enumerate((0, 1, 5)):
                cov[6 * row + col] = p3_i[j] + (_ODOM_FLOOR if i == j else 0.0)
        cov[14] = cov[7] * z1 * z1 + _ODOM_FLOOR  # z = z(y): its variance follows y's
        cov[21] = cov[28] = _UNKNOWN_VARIANCE
        msg.pose.covariance = cov
        msg.twist.twist.linear.x = o.v
        msg.twist.twist.angular.z = o.omega
        var_v, var_w = o.twist_variances(self._v_std)
        tcov = [0.0] * 36
        tcov[0] = var_v
        tcov[7] = tcov[14] = 1e-6  # no side slip, no vertical speed (nonholonomic)
        tcov[21] = tcov[28] = _UNKNOWN_VARIANCE
        tcov[35] = var_w
        msg.twist.covariance = tcov
        self._odom_pub.publish(msg)
        if self._odom_tf is not None:
            self._odom_tf.publish(msg)


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run walkassist_ros mpc_controller --ros-args --params-file config/walkassist.yaml``."""
    return run_node(MpcController, args)


if __name__ == '__main__':
    raise SystemExit(main())
