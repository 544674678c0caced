"""mpc_controller's inputs: each sensor message checked (finite, in range, fresh), the slope estimate, the route.

:class:`SensorInputs` is a mixin of :class:`~walkassist_ros.nodes.mpc_controller.MpcController`:
its callbacks keep the state that the torque callback reads (the force [N], the slope [rad],
the validity of each input), so they share the node's attributes rather than passing them.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from typing import Any

from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import Imu

from walkassist_ros.bag.decode import message_decoder
from walkassist_ros.bag.errors import ReaderError
from walkassist_ros.control.errors import PlanningError
from walkassist_ros.control.guidance import Guidance
from walkassist_ros.control.odometry import WheelGyroOdometry
from walkassist_ros.control.params import Config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.slope import SlopeEstimator
from walkassist_ros.control.terrain import Terrain
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import check_finite, check_fresh, now_sec, quaternion_yaw, to_sec, to_time_msg
from walkassist_ros.nodes.diagnostics import ERROR, OK, WARN, Diagnostics

__all__ = ['SensorInputs']

#: Wheel-speed change [rad/s] always plausible between samples (quantised speeds), beside limits.max_wheel_accel.
_SPEED_SLACK = 0.5
#: The wheel names wheel_states carries first (topics.WHEEL_NAMES), for the per-sample check.
_WHEEL_0, _WHEEL_1 = topics.WHEEL_NAMES[:2]


class SensorInputs:
    """The input callbacks and checks of the controller node (a mixin: see the module docstring)."""

    # the node's state these methods keep (set in MpcController._init_state and _apply_node_values)
    diagnostics: Diagnostics
    _lock: threading.Lock
    _config: Config
    _guidance: Guidance
    _terrain: Terrain
    _odom: WheelGyroOdometry
    _slope: SlopeEstimator
    _route: tuple[Pose2D, ...]
    _next_step: float
    _timer_since: float | None
    _force: float
    _force_stamp: float | None
    _force_ok: bool
    _force_reason: str
    _alpha: float
    _imu_stamp: float | None
    _fx_raw: float
    _fx_lagged: float | None
    _fx_t: float
    _acc: float | None
    _imu_ok: bool
    _imu_reason: str
    _wheel_ok: bool
    _wheel_reason: str
    _accel_tau: float
    _max_age_wheel: float
    _max_age_force: float
    _max_age_imu: float
    _max_wheel_speed: float
    _max_wheel_accel: float
    _max_force: float
    _max_specific_force: float
    _max_future: float
    _samples: int
    _last_wheel_rx: float
    _command: Callable[..., Any]

    def _init_input_state(self) -> None:
        """No input yet: no force, the slope of the terrain map, every input invalid."""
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

    def _from_cdr(self, what: str, cls: type, callback: Callable[[Any], None], parse: Callable[[bytes], Any],
                  take_fields: Callable[..., None]) -> Callable[[Any], None]:
        """``callback`` of a raw subscription: the fields ``parse`` reads from the CDR (nodes/cdr_inputs.py).

        ``parse`` reads the fields the callback uses straight from little-endian CDR and they go
        to ``take_fields`` (what ``callback`` does with a message's fields), without building a
        message: some 3 us a sample less than decoding the three 200 Hz inputs, some 10 us less
        than rclpy's deserializer. Anything ``parse`` does not take (big-endian CDR, data cut
        short or malformed) is decoded in full by bag/decode.py (the same message as rclpy
        builds); data that is not CDR of ``cls`` refuses the input (:meth:`_refuse`) with the
        decoder's reason. A message object (a test, the replay over topics) goes to ``callback``,
        a tuple of the fields as ``parse`` returns them (the replay's direct transport) to
        ``take_fields``.
        """
        decode = message_decoder(cls)

        def take(data: Any) -> None:
            kind = type(data)
            if kind is bytes:
                fields = parse(data)
                if fields is not None:
                    take_fields(*fields)
                    return
                try:
                    msg = decode(data)
                except ReaderError as err:
                    self._refuse(what, f'{what}: {err}')
                    return
                callback(msg)
            elif kind is tuple:
                take_fields(*data)
            else:
                callback(data)
        return take

    def _refuse(self, what: str, reason: str) -> None:
        """Input ``what`` could not be read: it is invalid, as for a bad value (bad wheel states brake now)."""
        now = now_sec(self)
        with self._lock:
            if what == 'user_force':
                self._set_force_state(False, reason)
            elif what == 'imu':
                self._set_imu_bad(reason)
            else:
                self._wheel_fault(reason, now)
                self._command(now, to_time_msg(max(now, 0.0)), self._odom.wheel_speeds, fault=True)

    def _map_slope(self, y: float) -> float:
        return math.atan(self._terrain.eval_scalar(y)[1])

    def _on_force(self, msg: WrenchStamped) -> None:
        force = msg.wrench.force
        self._take_force(msg.header.stamp, force.x, force.y, force.z)

    def _take_force(self, header_stamp: Any, f: float, fy: float, fz: float) -> None:
        """A user_force sample: its stamp (builtin_interfaces/Time), force x, y, z [N] (handles' frame)."""
        now = now_sec(self)
        stamp = to_sec(header_stamp)
        age = now - stamp
        reason = None
        if not (math.isfinite(f) and math.isfinite(fy) and math.isfinite(fz) and abs(f) <= self._max_force
                and (header_stamp.sec != 0 or header_stamp.nanosec != 0)
                and -self._max_future <= age <= self._max_age_force):
            # a bad sample: the generic checks give its reason
            reason = check_finite('user_force', (f, fy, fz))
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
        self._take_imu(msg.header.stamp, a.x, a.y, a.z, msg.angular_velocity.z, msg.angular_velocity_covariance[0])

    def _take_imu(self, header_stamp: Any, fx: float, fy: float, fz: float, rate: float, rate_var: float) -> None:
        """An imu sample: stamp, specific force [m/s^2], yaw rate [rad/s] and its variance (-1: no gyro, REP 145)."""
        now = now_sec(self)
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
                if rate_var != -1.0:  # -1: no gyro (REP 145)
                    self._odom.add_gyro(self._imu_stamp, rate)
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

    def _check_wheels(self, header_stamp: Any, names: Sequence[str], position: Sequence[float],
                      velocity: Sequence[float], now: float, stamp: float) -> str | None:
        """None if the sample is usable (two wheels, finite, in range, fresh at ``now`` [s]), else why.

        ``stamp`` [s] is the header stamp's ``to_sec``. A good sample passes the plain
        comparisons below; anything else gets its reason from the generic checks.
        """
        if len(velocity) < 2:
            return f'wheel_states: {len(velocity)} velocities, need 2 ({", ".join(topics.WHEEL_NAMES)})'
        if names and (len(names) < 2 or names[0] != _WHEEL_0 or names[1] != _WHEEL_1):
            return f'wheel_states: names {list(names)}, expected {list(topics.WHEEL_NAMES)}'
        w_r, w_l = velocity[0], velocity[1]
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
