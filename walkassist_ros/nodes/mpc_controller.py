"""mpc_controller: the slope guidance (Section VI) and the torque law (13) as a ROS 2 node.

A thin shell over the library: :class:`~walkassist_ros.control.guidance.Guidance`
plans the gains every period, :func:`~walkassist_ros.control.law.torque_law` turns the
gains of the moment and the wheel speeds [rad/s] of each ``wheel_states`` message into a
``wheel_torque_cmd`` [N m], :func:`~walkassist_ros.control.slope.slope_from_specific_force`
gives the slope [rad] from the ``imu``. Beside the node: its parameters (:mod:`.mpc_params`),
input checks (:mod:`.mpc_inputs`), pose store (:mod:`.mpc_pose`), load estimate
(:mod:`.mpc_load`) and output messages (:mod:`.mpc_outputs`).

Timing: the guidance steps fall on the node clock's grid ``k * guidance.period``; the step of a
slot runs with its first wheel-state sample, after that sample's torque is out (``async_step``,
which defers the odometry's publication too), and a timer every period publishes /diagnostics
and steps when no sample did. The three 200 Hz inputs are taken as CDR and decoded by the bag
layer's generated decoder. Frames: ``odom`` and ``base_link`` with ``frame_prefix`` in front
(odom -> base_link on /tf with ``odom.publish_tf``). Safety: every input is checked (finite, in
range, fresh on the node clock); a bad force reads as released handles, stale or invalid wheel
states or imu ramp the active torque out over ``fault.ramp_time`` and brake with
``fault.brake_gain``, and all recover by themselves. docs/nodes.md, "Timing of mpc_controller"
and "Safety behaviour (mpc_controller)", has the whole of both.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Sequence
from typing import Any

import rclpy
import rclpy.clock
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import InertiaStamped, PoseWithCovarianceStamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.control.guidance import Action, GainSchedule, Guidance, GuidanceOutput, Measurement
from walkassist_ros.control.law import TorqueCommand, torque_law
from walkassist_ros.control.odometry import WheelGyroOdometry
from walkassist_ros.control.params import Config, Mode
from walkassist_ros.control.path import Pose2D
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.cdr_inputs import parse_imu, parse_wheel_states, parse_wrench
from walkassist_ros.nodes.checks import now_sec, to_sec, to_time_msg
from walkassist_ros.nodes.diagnostics import ERROR, OK, STALE, WARN, Diagnostics
from walkassist_ros.nodes.mpc_guard import CallbackGuard
from walkassist_ros.nodes.mpc_inputs import SensorInputs
from walkassist_ros.nodes.mpc_load import LoadTracker
from walkassist_ros.nodes.mpc_outputs import OdometryOutput, StepOutput
from walkassist_ros.nodes.mpc_params import NODE_SPECS, ControllerParameters, odometry_params, watchdog_period
from walkassist_ros.nodes.mpc_pose import PoseStore, SavedPose, resolve_pose_file
from walkassist_ros.nodes.odom_tf import make_odom_tf
from walkassist_ros.nodes.params import (
    config_cross_check,
    config_from_values,
    config_param_specs,
    declare_parameters,
    install_validator,
)
from walkassist_ros.nodes.spin import run_node

__all__ = ['MpcController', 'NODE_SPECS', 'STEP_DELAY', 'main']

#: Wall time [s] from a slot sample to its asynchronous guidance step (``async_step``): the executor
#: first hands the torque command to its subscribers in this process (a drive node; ~0.4 ms through
#: the middleware here), the step runs after that and well before the next sample (5 ms). A replay
#: fires steady-clock timers when they are armed (its time is the bag's).
STEP_DELAY = 1e-3

#: Actions whose brake engages the holding brake as soon as the walker stands.
_HOLD_AT_REST = frozenset({Action.GOAL, Action.RELEASED, Action.INVALID, Action.STALLED})


class MpcController(SensorInputs, ControllerParameters, CallbackGuard, Node):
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
        self._init_state()

        self.diagnostics = Diagnostics(self, hardware_id='walker')
        self._new_load()
        #: The pose: trusted or unknown, its file, a resume after a crash (nodes/mpc_pose.py).
        self._poses = PoseStore(resolve_pose_file(str(values['pose_file']), self.get_fully_qualified_name()),
                                bool(values['initial_pose.trusted']), self._odom, self._set_pose, self.diagnostics)
        self._poses.load()
        self._validator = install_validator(self, self._specs, cross_check=config_cross_check(),
                                            on_change=self._on_parameters)
        self._init_outputs(values)
        self._init_inputs()
        for what in ('wheel_states', 'user_force', 'imu'):
            self.diagnostics.set(what, STALE, f'no {what} yet')
        self.diagnostics.set('route', WARN, 'no route yet (waypoints)')
        self.diagnostics.set('progress', OK, 'no route')
        self._poses.report()
        self._poses.save(clean=False)
        self.get_logger().info(f'mpc_controller up: {self._config.mode.value} mode, period '
                               f'{self._config.guidance.period} s')

    def _init_state(self) -> None:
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
        #: The newest accepted sample's header stamp, and whether its odometry waits for the deferred callback.
        self._odom_stamp: Any = None
        self._odom_pending = False
        self.last_command: TorqueCommand | None = None
        self._init_input_state()
        self._ramp = 1.0  # active-torque factor in [0, 1]
        self._ramp_time = -math.inf
        self._last_wheel_rx = -math.inf
        self._samples = 0
        self._fault_flag = False
        self._order_warned = False
        self._step_count = 0
        self._hold_at_rest = False  # the current action asks for the holding brake once the walker stands
        self._held = False  # the last command asked for the holding brake
        self._errors = 0
        self._error_in_period = False

    def _init_outputs(self, values: dict[str, Any]) -> None:
        """Publishers and the messages the 200 Hz outputs are filled into, and /tf if asked for."""
        self._torque_pub = self.create_publisher(JointState, topics.WHEEL_TORQUE_CMD, topics.CONTROL_QOS)
        odom_pub = self.create_publisher(Odometry, topics.ODOM, topics.CONTROL_QOS)
        # the 200 Hz outputs are filled in place and published (publish serializes at once): building
        # a JointState or Odometry with its nested defaults costs more than the torque law
        self._frame_odom = topics.prefixed(str(values['frame_prefix']), topics.FRAME_ODOM)
        self._frame_base = topics.prefixed(str(values['frame_prefix']), topics.FRAME_BASE)
        self._cmd_msg = JointState()
        self._cmd_msg.header.frame_id = self._frame_base
        self._cmd_msg.name = list(topics.WHEEL_NAMES)
        self._plan_msg = Path()
        self._plan_msg.header.frame_id = self._frame_odom
        odom_msg = Odometry()
        odom_msg.header.frame_id = self._frame_odom
        odom_msg.child_frame_id = self._frame_base
        odom_tf = None
        if values['odom.publish_tf']:
            odom_tf, why = make_odom_tf(self, self._frame_odom, self._frame_base)
            self.diagnostics.set('tf', OK if odom_tf is not None else WARN, why)
        #: odom (and /tf) and the odometry's diagnostic (nodes/mpc_outputs.py).
        self._odom_out = OdometryOutput(odom_pub, odom_msg, odom_tf, self.diagnostics)
        plan_pub = self.create_publisher(Path, topics.PLAN, topics.CONTROL_QOS)
        status_pub = self.create_publisher(DiagnosticStatus, topics.GUIDANCE_STATUS, topics.CONTROL_QOS)
        #: Each step's guidance_status and plan (nodes/mpc_outputs.py).
        self._step_out = StepOutput(self.get_name(), status_pub, plan_pub, self._plan_msg, self._frame_odom,
                                    self.diagnostics)
        self._load_pub = self.create_publisher(InertiaStamped, topics.LOAD, topics.CONTROL_QOS)
        self._load_msg = InertiaStamped()
        self._load_msg.header.frame_id = self._frame_base

    def _init_inputs(self) -> None:
        """Subscriptions and timers: the sensors in one callback group, the guidance in another."""
        sensors = MutuallyExclusiveCallbackGroup()
        guidance = MutuallyExclusiveCallbackGroup()
        # force and imu first: an executor that finds all three ready takes them in this order, so a
        # sample's torque uses the force and slope of the same instant
        guard, cdr = self._guarded, self._from_cdr  # the 200 Hz inputs taken as CDR (nodes/cdr_inputs.py)
        for cls, topic, what, on_msg, parse, take in (
                (WrenchStamped, topics.USER_FORCE, 'user_force', self._on_force, parse_wrench, self._take_force),
                (Imu, topics.IMU, 'imu', self._on_imu, parse_imu, self._take_imu),
                (JointState, topics.WHEEL_STATES, 'wheel_states', self._on_wheel_states, parse_wheel_states,
                 self._take_wheels)):
            self.create_subscription(cls, topic, guard(what, cdr(what, cls, on_msg, parse, take)), topics.CONTROL_QOS,
                                     callback_group=sensors, raw=True)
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
        self._watchdog = self.create_timer(watchdog_period(self._values), guard('watchdog', self._on_watchdog),
                                           callback_group=sensors)

    # -- the load estimate (nodes/mpc_load.py) ---------------------------------------------------

    def _new_load(self) -> None:
        """A load estimate for the current Config (nodes/mpc_load.py), at the model's mass."""
        self._loads = LoadTracker(self._config, self.diagnostics)
        #: The robot of law (13) and the guidance step: the model with the applied mass.
        self._robot = self._config.robot

    def _load_sample(self, stamp: float, effort: Sequence[float]) -> None:
        """One sample of the load estimate, eq. (L1), at the wheel-state rate (efforts [N m]; LoadTracker.add)."""
        self._loads.add(stamp, effort, self.last_command, self._force if self._force_ok else math.nan,
                        self._fx_raw if self._imu_ok else math.nan, self._odom.v, held=self._held)

    def _step_mass(self, t: float) -> float:
        """At a guidance step at t [s]: apply the mass [kg] announced at the last step, announce the estimate now."""
        mass = self._loads.step(t)
        self._robot = self._guidance.robot_with(mass)
        msg = self._load_msg
        msg.header.stamp = to_time_msg(max(t, 0.0))
        msg.inertia.m = float(self._loads.announced.announced)
        self._load_pub.publish(msg)
        self._loads.report(self._robot.mass, self._step_count)
        return mass

    def _initial_odometry(self) -> WheelGyroOdometry:
        v = self._values
        x, y, th = float(v['initial_pose.x']), float(v['initial_pose.y']), float(v['initial_pose.theta'])
        return WheelGyroOdometry(odometry_params(v, self._config), self._terrain, x, y, th)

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

    # -- the pose: trusted or unknown (nodes/mpc_pose.py) ------------------------------------------

    @property
    def _pose_ok(self) -> bool:
        """Whether the odometry pose is one to guide from (initial_pose.trusted, initialpose, a resume)."""
        return self._poses.ok

    @property
    def _pose_reason(self) -> str:
        """Why the pose is not one to guide from."""
        return self._poses.reason

    @property
    def _resume(self) -> SavedPose | None:
        """The saved pose the next wheel positions are checked against (None: none)."""
        return self._poses.resume

    def _try_resume(self, positions: tuple[float, float]) -> None:
        """Dead-reckon the wheel turns [rad] since the saved pose; too much motion: the pose stays unknown."""
        self._poses.try_resume(positions, self._config.robot, self._resume_max)

    def _set_pose(self, x: float, y: float, theta: float) -> None:
        self._odom.reset_pose(x, y, theta)
        self._guidance.reset_progress()  # a new pose: the progress monitor starts over (ends a stop)
        self._poses.ok = True
        self._next_step = -math.inf  # guide from the new pose at the next sample

    def _on_initial_pose(self, msg: PoseWithCovarianceStamped) -> None:
        self._poses.on_initial_pose(msg, self._frame_odom, self._lock)

    def destroy_node(self) -> None:
        """Mark the pose file clean (a normal stop), then destroy the node."""
        try:
            self._poses.save(clean=True)
        finally:
            super().destroy_node()

    # -- the fast path: wheel states -> torque ----------------------------------------------------

    def _on_wheel_states(self, msg: JointState) -> None:
        self._take_wheels(msg.header.stamp, msg.name, msg.position, msg.velocity, msg.effort)

    def _take_wheels(self, header_stamp: Any, names: Sequence[str], position: Sequence[float],
                     velocity: Sequence[float], effort: Sequence[float]) -> None:
        """A wheel_states sample (stamp; positions [rad], speeds [rad/s], efforts [N m] of WHEEL_NAMES): the torque."""
        now = now_sec(self)
        stamp = to_sec(header_stamp)
        reason = self._check_wheels(header_stamp, names, position, velocity, now, stamp)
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
                w_r, w_l = velocity[0], velocity[1]
                reason = self._implausible(w_r, w_l, stamp)
            if reason is not None:
                # refused: never decides a torque; the fault brake acts on the last valid speeds
                self._wheel_fault(reason, now)
                self._command(now, header_stamp, o.wheel_speeds, fault=True)
                return
            positions = (position[0], position[1]) if len(position) >= 2 else None
            if self._resume is not None and positions is not None:
                self._try_resume(positions)
            v_prev, t_prev = o.v, o.stamp
            o.update(stamp, positions, (w_r, w_l))
            dt = stamp - t_prev
            known = math.isfinite(dt) and 0.0 < dt <= 10.0 * self._max_age_wheel
            self._acc = (o.v - v_prev) / dt if known else None
            self._load_sample(stamp, effort)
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
            self._samples += 1
            odom_due = self._samples % self._odom_every == 0
            if self._async_step:
                # off the latency path: the slot's measurement snapshot for the step, and the odometry, go
                # out in the deferred callback (STEP_DELAY later; the torque command's subscribers first)
                if due:
                    self._due = self._measurement(stamp, mass=False)
                    self._next_step = self._slot_after(stamp)
                if odom_due or self._odom_pending:
                    # (a sample before the callback ran: the odometry published is the newest, with its stamp)
                    self._odom_pending = True
                    self._odom_stamp = header_stamp
                if due or odom_due:
                    self._step_timer.reset()
            elif odom_due:
                self._publish_odom(header_stamp)
            if self._unpublished is not None:
                self._flush_step()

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
        """Deferred callback (one-shot timer): the pending odometry, then the step of the slot sample's snapshot."""
        self._step_timer.cancel()
        with self._lock:
            if self._odom_pending:
                self._odom_pending = False
                self._publish_odom(self._odom_stamp)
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
            self._poses.save(clean=False)
            self._odom_out.report(self._odom, self._disagreement_warn)
        if not self._error_in_period and self.diagnostics.level('internal') == ERROR:
            self.diagnostics.set('internal', OK, 'no callback failed for a period', {'errors': self._errors})
        self._error_in_period = False
        self.diagnostics.publish()

    # -- outputs ---------------------------------------------------------------------------------

    def _publish_step(self, out: GuidanceOutput) -> None:
        """The step's guidance_status and plan (nodes/mpc_outputs.py)."""
        self._step_out.publish(out, self._config.mode, self._robot.mass, self._loads.estimator.mass, self._terrain,
                               self._plan_samples)

    def _publish_odom(self, stamp_msg: Any) -> None:
        """The odometry on odom (and /tf), stamped ``stamp_msg`` (like the wheel-state sample)."""
        self._odom_out.publish(stamp_msg, self._odom, self._terrain, self._v_std)


def main(args: Sequence[str] | None = None) -> int:
    """``ros2 run walkassist_ros mpc_controller --ros-args --params-file config/walkassist.yaml``."""
    return run_node(MpcController, args)


if __name__ == '__main__':
    raise SystemExit(main())
