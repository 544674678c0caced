"""mpc_controller's output messages: the guidance status and plan of each step, the odometry and its diagnostic.

Each message is filled in place and published (publish serializes at once): building one
with its nested defaults costs more than the torque law. The fields the outputs change are
written through the messages' slots (as the bag layer's decoder builds its messages; the
values are Python ints and floats, the fields' types), the plan's stamps and the covariances
in bulk; test/nodes/test_mpc_outputs.py holds every message to the bytes of one built anew.
"""

from __future__ import annotations

import math
from math import cos, sin
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.publisher import Publisher

from walkassist_ros.control.guidance import Action, GuidanceOutput
from walkassist_ros.control.odometry import WheelGyroOdometry
from walkassist_ros.control.params import Mode
from walkassist_ros.control.progress import Level
from walkassist_ros.control.terrain import Terrain
from walkassist_ros.nodes.checks import time_parts, yaw_quaternion
from walkassist_ros.nodes.diagnostics import ERROR, OK, WARN, Diagnostics, make_status
from walkassist_ros.nodes.odom_tf import OdomTfBroadcaster

__all__ = ['OdometryOutput', 'StepOutput']

_UNKNOWN_VARIANCE = 1e6  # roll and pitch are not estimated (REP 145 style "large variance")
#: Variance floor [m^2, rad^2] of the published pose (float rounding, the counts' last digit).
_ODOM_FLOOR = 1e-6
#: The progress monitor's levels as diagnostic levels.
_PROGRESS_LEVELS = {Level.OK: OK, Level.WARN: WARN, Level.ERROR: ERROR}


class StepOutput:
    """A guidance step's outputs: its status on guidance_status, diagnostics ``guidance``/``progress``, the plan."""

    def __init__(self, name: str, status_pub: Publisher, plan_pub: Publisher, plan_msg: Path, frame_odom: str,
                 diagnostics: Diagnostics) -> None:
        """``name``: the node's, in the status name; ``plan_msg``: the Path filled in place (frame ``frame_odom``)."""
        self._name = name
        self._status_pub = status_pub
        self._plan_pub = plan_pub
        self._plan_msg = plan_msg
        self._plan_poses: list[PoseStamped] = []
        #: Each pose's header stamp, position and orientation (filled in place).
        self._plan_slots: list[tuple[Any, Any, Any]] = []
        self._frame_odom = frame_odom
        self._diagnostics = diagnostics

    def publish(self, out: GuidanceOutput, mode: Mode, mass: float, mass_estimate: float, terrain: Terrain,
                plan_samples: int) -> None:
        """The status of ``out`` (gains [N m s/rad], ``mass`` applied and ``mass_estimate`` [kg]), then its plan."""
        k_r, k_l = out.schedule.gains(out.t) if math.isfinite(out.t) else (math.nan, math.nan)
        level = OK
        if out.action in (Action.RELEASED, Action.INVALID):
            level = WARN
        values = {
            'action': out.action.value, 'K_r': k_r, 'K_l': k_l, 'p': out.p, 'a': out.a, 'n': out.n,
            'planner': out.planner, 'waypoint': out.waypoint_index, 'goal_reached': out.goal_reached,
            'mode': mode.value, 't_f': out.t_f, 't': out.t,
            't_ns': round(out.t * 1e9) if math.isfinite(out.t) else -1,  # full precision (integer ns)
            'arrival_time': out.arrival_time if out.arrival_time is not None else math.nan,
            'hold': out.hold, 'saturated': out.saturated,
            'mass': mass, 'mass_estimate': mass_estimate,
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
            self._diagnostics.set('progress', _PROGRESS_LEVELS[verdict.level], verdict.message,
                                  {**verdict.values, 'since': verdict.since, 't': verdict.t})
        status = make_status(f'{self._name}: guidance', level, message, values)
        self._status_pub.publish(status)
        self._diagnostics.set('guidance', level, 'step cut short: over its time budget' if overrun
                              else out.action.value,
                              {'action': out.action.value, 'waypoint': out.waypoint_index, 'message': out.message})
        if out.schedule.pieces:
            self._publish_plan(out, terrain, plan_samples)

    def _publish_plan(self, out: GuidanceOutput, terrain: Terrain, samples: int) -> None:
        """The predicted poses [m, rad] of ``out`` (``samples`` of them, z on ``terrain``) on plan.

        The poses are this object's PoseStamped messages, filled through their slots (as the
        bag layer's decoder fills its messages): Python ints and floats, the fields' types.
        """
        pred = out.predicted(samples)
        path = self._plan_msg
        stamp = path.header.stamp
        stamp._sec, stamp._nanosec = time_parts(max(out.t, 0.0))
        cols = [pred['t'], pred['x'], pred['y'], pred['theta']]
        t, x, y, theta = (c.tolist() for c in cols)
        if not math.isfinite(sum(t) + sum(x) + sum(y) + sum(theta)):  # (finite only if every term is)
            keep = np.isfinite(cols).all(axis=0)  # a non-finite prediction is left out, never published
            cols = [c[keep] for c in cols]
            t, x, y, theta = (c.tolist() for c in cols)
        ns = np.rint(np.maximum(cols[0], 0.0) * 1e9).astype(np.int64)  # round(max(t, 0) * 1e9), half to even
        secs, nsecs = (ns // 1_000_000_000).tolist(), (ns % 1_000_000_000).tolist()
        n = len(t)
        poses, slots = self._plan_poses, self._plan_slots
        while len(poses) < n:
            ps = PoseStamped()
            ps.header.frame_id = self._frame_odom
            poses.append(ps)
            slots.append((ps.header.stamp, ps.pose.position, ps.pose.orientation))  # orientation x = y = 0
        z_of = terrain.eval_scalar
        for (st, pos, q), sec, nsec, xi, yi, th in zip(slots, secs, nsecs, x, y, theta):
            st._sec, st._nanosec = sec, nsec
            pos._x, pos._y, pos._z = xi, yi, float(z_of(yi)[0])
            q._z, q._w = sin(0.5 * th), cos(0.5 * th)  # yaw_quaternion(th)
        if len(path.poses) != n:
            path.poses = poses[:n]
        self._plan_pub.publish(path)


class OdometryOutput:
    """The odometry on odom (and /tf), and the wheel/gyro agreement on /diagnostics (``odometry``)."""

    def __init__(self, odom_pub: Publisher, odom_msg: Odometry, odom_tf: OdomTfBroadcaster | None,
                 diagnostics: Diagnostics) -> None:
        """``odom_msg``: the Odometry filled in place (its frames set); ``odom_tf``: None for no /tf."""
        self._odom_pub = odom_pub
        self._odom_msg = odom_msg
        self._odom_tf = odom_tf
        self._diagnostics = diagnostics
        self._warned = False  # the odometry status is WARN (wheel/gyro disagreement)
        # the parts filled in place (through their slots, as in the plan), and the covariances' constant entries
        odom_msg.pose.covariance = np.zeros(36)
        odom_msg.pose.covariance[[21, 28]] = _UNKNOWN_VARIANCE  # roll, pitch
        odom_msg.twist.covariance = np.zeros(36)
        odom_msg.twist.covariance[[7, 14]] = 1e-6  # no side slip, no vertical speed (nonholonomic)
        odom_msg.twist.covariance[[21, 28]] = _UNKNOWN_VARIANCE
        pose, twist = odom_msg.pose.pose, odom_msg.twist.twist
        self._slots = (odom_msg.header, pose.position, pose.orientation, odom_msg.pose.covariance, twist.linear,
                       twist.angular, odom_msg.twist.covariance)

    def publish(self, stamp_msg: Any, o: WheelGyroOdometry, terrain: Terrain, v_std: float) -> None:
        """Pose [m, rad] and twist [m/s, rad/s] of ``o`` with covariances (O8; z on ``terrain``; v_std [m/s])."""
        header, pos, q, cov, lin, ang, tcov = self._slots
        header._stamp = stamp_msg
        pos._x, pos._y, pos._z = o.x, o.y, o.z
        q._x, q._y, q._z, q._w = yaw_quaternion(o.theta)
        # x, y, yaw of the fused estimate (control/odometry.py, O8) with the floor on the diagonal
        xx, xy, xt, yy, yt, tt = o.pose_covariance_upper()
        floor = _ODOM_FLOOR
        cov[0], cov[7], cov[35] = xx + floor, yy + floor, tt + floor
        cov[1] = cov[6] = xy + 0.0  # (+ 0.0: -0.0 as 0.0, as the floor's zeros off the diagonal)
        cov[5] = cov[30] = xt + 0.0
        cov[11] = cov[31] = yt + 0.0
        z1 = terrain.eval_scalar(o.y)[1]
        cov[14] = (yy + floor) * z1 * z1 + floor  # z = z(y): its variance follows y's
        lin._x = o.v
        ang._z = o.omega
        tcov[0], tcov[35] = o.twist_variances(v_std)
        self._odom_pub.publish(self._odom_msg)
        if self._odom_tf is not None:
            self._odom_tf.publish(self._odom_msg)

    def report(self, o: WheelGyroOdometry, warn_rate: float) -> None:
        """The wheel/gyro agreement of ``o``: WARN beyond ``warn_rate`` [rad/s] (odom.disagreement_warn)."""
        d = o.disagreement()
        values = {'disagreement': d.rate, 'disagreement_expected': d.expected, 'turn_ratio': d.ratio,
                  'gyro': d.gyro, 'gyro_bias': d.bias, 'gyro_bias_stddev': d.bias_stddev, 'position_jumps': d.jumps,
                  'speed_intervals': d.speed_intervals,
                  'heading_stddev': math.sqrt(max(float(o.P[2, 2]), 0.0))}
        # hysteresis: WARN beyond odom.disagreement_warn, OK again below half of it
        limit = warn_rate * (0.5 if self._warned else 1.0)
        self._warned = d.gyro and abs(d.rate) > limit
        if not d.gyro:
            self._diagnostics.set('odometry', OK, 'wheels only (no gyro)', values)
        elif self._warned:
            self._diagnostics.set('odometry', WARN, 'wheels and gyro disagree (wheel slip, or a wrong half track '
                                  'or wheel radius): heading from the gyro', values)
        else:
            self._diagnostics.set('odometry', OK, 'wheels and gyro agree', values)
