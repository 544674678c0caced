"""mpc_controller's pose store: whether its pose is one to guide from, kept in ``pose_file`` and resumed after a crash.

The pose is trusted at start (``initial_pose.trusted``), or unknown until a pose comes on
/initialpose or is resumed: after an unclean stop the saved pose [m, rad] is dead-reckoned
along the wheel turns [rad] since it was saved (an arc), if they are small enough.
"""

from __future__ import annotations

import json
import math
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass

from geometry_msgs.msg import PoseWithCovarianceStamped

from walkassist_ros.control.odometry import WheelGyroOdometry
from walkassist_ros.control.params import RobotParams
from walkassist_ros.nodes.checks import check_finite, quaternion_yaw
from walkassist_ros.nodes.diagnostics import ERROR, OK, WARN, Diagnostics

__all__ = ['PoseStore', 'SavedPose', 'initial_pose_refusal', 'resolve_pose_file']


@dataclass(frozen=True, slots=True)
class SavedPose:
    """The pose in the file after an unclean stop: x, y [m], theta [rad], wheel positions (right, left) [rad]."""

    x: float
    y: float
    theta: float
    positions: tuple[float, float]


def resolve_pose_file(value: str, node_name: str) -> str:
    """The file of parameter ``pose_file`` = ``value`` for the node of fully qualified name ``node_name``.

    ``auto``: $ROS_HOME/walkassist/<node>.pose.json (ROS_HOME defaults to ~/.ros; the folder is
    created); empty: off; '' also when the folder cannot be made (the node runs without resume).
    """
    if value != 'auto':
        return os.path.expanduser(value)
    home = os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    name = node_name.strip('/').replace('/', '_')
    folder = os.path.join(home, 'walkassist')
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return ''  # reported when writing fails; the node still runs (without resume)
    return os.path.join(folder, f'{name}.pose.json')


def initial_pose_refusal(msg: PoseWithCovarianceStamped, frame_odom: str) -> str | None:
    """Why an /initialpose message is refused (frame, non-finite, |x|, |y| > 1e4 m, no unit quaternion), or None."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    frame = msg.header.frame_id.lstrip('/')
    if frame not in ('', frame_odom):
        return f'initialpose in frame {frame!r}: only {frame_odom!r} (or empty) is accepted'
    if check_finite('initialpose', (p.x, p.y, q.x, q.y, q.z, q.w)) is not None:
        return 'initialpose not finite'
    if max(abs(p.x), abs(p.y)) > 1e4 or abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1.0) > 1e-3:
        return 'initialpose out of range (|x|, |y| <= 1e4 m, unit quaternion)'
    return None


class PoseStore:
    """Trusted or unknown pose, its file, and the saved pose awaiting a resume (diagnostics ``pose``, ``pose_file``).

    ``ok``: the odometry pose is one to guide from; ``reason``: why not; ``resume``: the
    saved pose that the first wheel positions are checked against (None: none).
    """

    def __init__(self, path: str, trusted: bool, odom: WheelGyroOdometry,
                 set_pose: Callable[[float, float, float], None], diagnostics: Diagnostics) -> None:
        """Pose file ``path`` ('' : none), ``trusted``: initial_pose.* is where the walker stands.

        ``odom``: the odometry whose pose is kept; ``set_pose(x, y, theta)`` [m, rad]: the node
        takes a new pose (and sets ``ok``).
        """
        self.path = path
        self.ok = trusted
        self.reason = 'pose unknown: waiting for initialpose'
        self.resume: SavedPose | None = None
        self._odom = odom
        self._set_pose = set_pose
        self._diagnostics = diagnostics

    def report(self) -> None:
        """The pose's state on /diagnostics (``pose``): OK when known, else ERROR with the reason."""
        if self.ok:
            self._diagnostics.set('pose', OK, 'pose known')
        else:
            self._diagnostics.set('pose', ERROR, f'{self.reason}: no guidance, brake and hold')

    def load(self) -> None:
        """After an unclean stop (the file says so, or cannot be read), the pose must be resumed or given."""
        path = self.path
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
            self.ok = False
            self.reason = f'pose file {path} unreadable after a stop ({type(err).__name__})'
            return
        self.resume = SavedPose(record['x'], record['y'], record['theta'], (positions[0], positions[1]))
        self.ok = False
        self.reason = 'resuming after an unclean stop: checking the saved pose against the wheel positions'

    def save(self, *, clean: bool) -> None:
        """Keep the pose and the wheel positions in the file (atomically); ``clean`` at a normal stop."""
        if not self.path or not self.ok:
            return
        o = self._odom
        data = {'x': o.x, 'y': o.y, 'theta': o.theta, 'positions': list(o.positions), 'clean': clean,
                'stamp': o.stamp if math.isfinite(o.stamp) else None}
        tmp = f'{self.path}.tmp'
        try:
            with open(tmp, 'w', encoding='utf-8') as f:
                json.dump(data, f)
            os.replace(tmp, self.path)
        except OSError as err:
            self._diagnostics.set('pose_file', WARN, f'cannot write the pose file ({type(err).__name__})',
                                  {'file': self.path, 'error': str(err)})

    def try_resume(self, positions: tuple[float, float], robot: RobotParams, max_motion: float) -> None:
        """Dead-reckon the saved pose along the wheel turns since (an arc, eq. (14)); the saved pose is used once.

        ``positions``: the wheels' positions now [rad]; ``max_motion`` [rad]: the largest turn
        of either wheel still dead-reckoned. Beyond it (or not finite) the pose stays unknown.
        """
        rec, self.resume = self.resume, None
        assert rec is not None
        d_r, d_l = positions[0] - rec.positions[0], positions[1] - rec.positions[1]
        if not (math.isfinite(d_r) and math.isfinite(d_l)) or max(abs(d_r), abs(d_l)) > max_motion:
            self.reason = (f'pose unknown: the wheels turned beyond {max_motion:.3g} rad since the saved '
                           'pose; waiting for initialpose')
            self.report()
            return
        r, b = robot.wheel_radius, robot.half_track
        ds, dth = 0.5 * r * (d_r + d_l), 0.5 * r * (d_r - d_l) / b
        th_mid = rec.theta + 0.5 * dth
        self._set_pose(rec.x + ds * math.cos(th_mid), rec.y + ds * math.sin(th_mid), rec.theta + dth)
        self._diagnostics.set('pose', OK, 'resumed from the pose file after an unclean stop',
                              {'x': self._odom.x, 'y': self._odom.y, 'theta': self._odom.theta})

    def on_initial_pose(self, msg: PoseWithCovarianceStamped, frame_odom: str, lock: threading.Lock) -> None:
        """A pose on /initialpose (frame ``frame_odom`` or empty): taken under ``lock`` and saved, or refused."""
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        reason = initial_pose_refusal(msg, frame_odom)
        if reason is not None:
            self._diagnostics.set('initialpose', WARN, f'refused: {reason}')
            return
        with lock:
            self.resume = None
            self._set_pose(p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w))
            self.save(clean=False)
        self._diagnostics.set('initialpose', OK, 'pose set from initialpose',
                              {'x': p.x, 'y': p.y, 'theta': self._odom.theta})
        self.report()
