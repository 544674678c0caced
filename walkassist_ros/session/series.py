"""A recorded session as time series: topic look-up and the arrays that ``walkassist plot`` draws.

:func:`find_topics` maps the walker's topic names (``walkassist_ros/nodes/topics.py``,
relative) to the names in a bag: ``/wheel_states``, or ``/walker1/wheel_states`` when the
walker ran in a namespace; the types are checked, and a missing topic or a wrong type
is a :class:`~walkassist_ros.bag.errors.ReaderError` naming it.

:func:`session_log` turns a bag into the log of ``walkassist sim`` (the keys of
``walkassist_ros.sim.walk.LOG_COLUMNS``) on one time grid (the odom stamps, else the
wheel_states stamps), in walk time (s since the first wheel_states stamp):

| key | from |
|---|---|
| x, y, z, theta, v, omega | odom (pose, yaw, twist); else wheel_states integrated (eq. 14 inverted, terrain's slope) |
| tau_r, tau_l | wheel_torque_cmd effort (zero-order hold) |
| K_r, K_l | guidance_status key-values (zero-order hold from each status's log time) |
| F | user_force force.x (linear interpolation) |

and the waypoints (the last waypoints message) as (x, y, theta).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from walkassist_ros.bag.errors import ReaderError
from walkassist_ros.bag.metadata import TopicInfo
from walkassist_ros.bag.msgdefs import normalize_type
from walkassist_ros.bag.reader import Reader
from walkassist_ros.control.params import load_config

__all__ = ['CONTRACT_TYPES', 'SessionLog', 'find_topics', 'session_log', 'stamp_ns']

#: The walker's topics (relative names as in topics.py; /diagnostics, /clock absolute) and their types.
CONTRACT_TYPES: dict[str, str] = {
    'wheel_states': 'sensor_msgs/msg/JointState',
    'wheel_torque_cmd': 'sensor_msgs/msg/JointState',
    'user_force': 'geometry_msgs/msg/WrenchStamped',
    'imu': 'sensor_msgs/msg/Imu',
    'goal_pose': 'geometry_msgs/msg/PoseStamped',
    'waypoints': 'nav_msgs/msg/Path',
    'odom': 'nav_msgs/msg/Odometry',
    'plan': 'nav_msgs/msg/Path',
    'guidance_status': 'diagnostic_msgs/msg/DiagnosticStatus',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/parameter_events': 'rcl_interfaces/msg/ParameterEvent',
}

ProgressFn = Callable[[int, int], None]


def stamp_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _candidates(topics: Mapping[str, TopicInfo], name: str) -> list[str]:
    if name.startswith('/'):
        return [name] if name in topics else []
    return sorted(t for t in topics if t == f'/{name}' or t.endswith(f'/{name}'))


def find_topics(topics: Mapping[str, TopicInfo], names: Iterable[str], *, required: Iterable[str] = (),
                namespace: str | None = None, path: str | os.PathLike[str] = 'bag',
                purpose: str = 'this') -> tuple[dict[str, str], str]:
    """Bag topic names of the walker topics ``names`` (relative, or absolute like /clock) and the namespace.

    A relative name matches ``/<name>`` or ``<namespace>/<name>``; the namespace is that of
    the first required topic found (``''`` for the root) unless given. Returns
    ``({name: bag topic}, namespace)`` for the names present; a required name that is
    missing or has another type than :data:`CONTRACT_TYPES` gives a ReaderError naming it.
    """
    required = list(required)
    wanted = list(dict.fromkeys([*required, *names]))
    found: dict[str, str] = {}
    ns = namespace
    for name in wanted:
        cands = _candidates(topics, name)
        if not name.startswith('/'):
            if ns is not None:
                cands = [c for c in cands if c == f'{ns}/{name}']
            elif len(cands) > 1 and f'/{name}' in cands:
                cands = [f'/{name}']
        if len(cands) > 1:
            msg = (f'{path}: topic {name} is ambiguous ({", ".join(cands)}); '
                   f'the bag holds more than one walker namespace')
            raise ReaderError(msg)
        if not cands:
            if name in required:
                have = ', '.join(f'{t} ({i.type})' for t, i in sorted(topics.items())) or 'none'
                where = f' in namespace {ns}' if ns else ''
                msg = (f'{path}: no topic {name}{where} ({CONTRACT_TYPES.get(name, "?")}), which {purpose} needs; '
                       f'the bag has: {have}')
                raise ReaderError(msg)
            continue
        topic = cands[0]
        expected = CONTRACT_TYPES.get(name)
        actual = topics[topic].type
        if expected is not None:
            try:
                same = normalize_type(actual) == expected
            except Exception:  # noqa: BLE001 - a type name normalize_type does not know is simply another type
                same = False
            if not same:
                msg = f'{path}: topic {topic} has type {actual or "(none)"}, {purpose} needs {expected}'
                raise ReaderError(msg)
        if topics[topic].serialization_format not in ('cdr', ''):
            msg = f'{path}: topic {topic} is serialized as {topics[topic].serialization_format}, not cdr'
            raise ReaderError(msg)
        found[name] = topic
        if ns is None and not name.startswith('/'):
            ns = topic[:-len(name) - 1]
    return found, ns or ''


@dataclass
class SessionLog:
    """A session as plot arrays (SI units; t in s of walk time) and its waypoints (x [m], y [m], theta [rad])."""

    log: dict[str, np.ndarray]
    waypoints: list[tuple[float, float, float]]
    #: Walk time zero: the first wheel_states stamp, ns.
    t0_ns: int
    #: Where x, y, theta came from: 'odom' or 'wheel_states (integrated)'.
    pose_source: str
    topics: dict[str, str] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """Span of the time grid, s."""
        t = self.log.get('t')
        return float(t[-1] - t[0]) if t is not None and len(t) > 1 else 0.0


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _hold(t_src: np.ndarray, v_src: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of (t_src, v_src) at ``t`` (NaN before the first sample)."""
    if not len(t_src):
        return np.full(len(t), np.nan)
    order = np.argsort(t_src, kind='stable')
    t_src, v_src = t_src[order], v_src[order]
    idx = np.searchsorted(t_src, t, side='right') - 1
    out = v_src[np.clip(idx, 0, None)].astype(float)
    out[idx < 0] = np.nan
    return out


def _integrate_wheels(ts: np.ndarray, w: np.ndarray, config: Any, pose0: tuple[float, float, float]
                      ) -> dict[str, np.ndarray]:
    """Dead reckoning from wheel speeds [rad/s] (midpoint rule, y on the slope), as mpc_controller does."""
    from walkassist_ros.control.terrain import terrain_from_config

    terrain = terrain_from_config(config.terrain, config.base_dir)
    r, b = config.robot.wheel_radius, config.robot.half_track
    v = 0.5 * r * (w[:, 0] + w[:, 1])
    om = 0.5 * r * (w[:, 0] - w[:, 1]) / b
    n = len(ts)
    x, y, th = np.empty(n), np.empty(n), np.empty(n)
    x[0], y[0], th[0] = pose0
    for k in range(1, n):
        dt = ts[k] - ts[k - 1]
        v_mid = 0.5 * (v[k] + v[k - 1])
        th_mid = th[k - 1] + 0.25 * (om[k] + om[k - 1]) * dt
        z1 = terrain.eval_scalar(y[k - 1])[1]
        x[k] = x[k - 1] + v_mid * math.cos(th_mid) * dt
        y[k] = y[k - 1] + v_mid * math.sin(th_mid) * dt / math.sqrt(1.0 + z1 * z1)
        th[k] = math.remainder(th[k - 1] + 0.5 * (om[k] + om[k - 1]) * dt, 2.0 * math.pi)
    z = np.asarray([terrain.eval_scalar(float(yy))[0] for yy in y])
    return {'x': x, 'y': y, 'z': z, 'theta': th, 'v': v, 'omega': om}


@dataclass
class _Rows:
    """What a session's messages give the plot, as read: stamped rows per quantity."""

    odom: list[tuple[int, float, float, float, float, float, float]] = field(default_factory=list)
    wheels: list[tuple[int, float, float]] = field(default_factory=list)
    torque: list[tuple[int, float, float]] = field(default_factory=list)
    gains: list[tuple[int, float, float]] = field(default_factory=list)
    force: list[tuple[int, float]] = field(default_factory=list)
    waypoints: list[tuple[float, float, float]] = field(default_factory=list)
    pose0: dict[str, float] = field(default_factory=dict)


def _read_rows(reader: Reader, found: dict[str, str], progress: ProgressFn | None) -> _Rows:
    """Read the found topics of the session once, in log-time order."""
    by_topic = {v: k for k, v in found.items()}
    total = sum(reader.topics[t].message_count for t in found.values())
    rows = _Rows()
    done = 0
    step = max(1, total // 100)
    for m in reader.messages(found.values()):
        name = by_topic[m.topic]
        msg = reader.deserialize(m)
        if name == 'odom':
            p = msg.pose.pose
            rows.odom.append((stamp_ns(msg.header.stamp), p.position.x, p.position.y, p.position.z,
                              _yaw(p.orientation), msg.twist.twist.linear.x, msg.twist.twist.angular.z))
        elif name == 'wheel_states':
            if len(msg.velocity) >= 2:
                rows.wheels.append((stamp_ns(msg.header.stamp), msg.velocity[0], msg.velocity[1]))
        elif name == 'wheel_torque_cmd':
            if len(msg.effort) >= 2:
                rows.torque.append((stamp_ns(msg.header.stamp), msg.effort[0], msg.effort[1]))
        elif name == 'guidance_status':
            kv = {k.key: k.value for k in msg.values}
            try:  # at the log time: the status's 't' has 6 significant digits only
                rows.gains.append((m.log_time_ns, float(kv['K_r']), float(kv['K_l'])))
            except (KeyError, ValueError):
                pass
        elif name == 'user_force':
            rows.force.append((stamp_ns(msg.header.stamp), msg.wrench.force.x))
        elif name == 'waypoints':
            rows.waypoints = [(ps.pose.position.x, ps.pose.position.y, _yaw(ps.pose.orientation)) for ps in msg.poses]
        elif name == '/parameter_events' and msg.node.endswith('mpc_controller'):
            from rclpy.parameter import parameter_value_to_python

            for p in msg.new_parameters:
                if p.name.startswith('initial_pose.'):
                    rows.pose0[p.name] = float(parameter_value_to_python(p.value))
        done += 1
        if progress is not None and done % step == 0:
            progress(done, total)
    if progress is not None:
        progress(total, total)
    return rows


def session_log(path: str | os.PathLike[str], *, config: Any = None, progress: ProgressFn | None = None,
                t0_ns: int | None = None) -> SessionLog:
    """The plot arrays of the session in bag ``path`` (see the module docstring).

    ``config`` (a library Config; default ``config/walkassist.yaml``) gives the wheel
    geometry and terrain for integrating wheel_states when the bag has no odom. ``t0_ns``
    sets walk time zero (default: the first wheel_states stamp, else the first odom stamp).
    Raises ReaderError when the bag has neither odom nor wheel_states.
    """
    want = ['odom', 'wheel_states', 'wheel_torque_cmd', 'guidance_status', 'user_force', 'waypoints',
            '/parameter_events']
    with Reader(path) as reader:
        found, _ = find_topics(reader.topics, want, path=reader.path, purpose='plot')
        if 'odom' not in found and 'wheel_states' not in found:
            have = ', '.join(sorted(reader.topics)) or 'none'
            msg = (f'{reader.path}: no topic odom (nav_msgs/msg/Odometry) or wheel_states '
                   f'(sensor_msgs/msg/JointState) to draw the path from; the bag has: {have}')
            raise ReaderError(msg)
        rows = _read_rows(reader, found, progress)
    if t0_ns is None:
        t0_ns = min(rows.wheels)[0] if rows.wheels else min(rows.odom)[0]
    if rows.odom:
        a = np.asarray(rows.odom, dtype=float)
        a = a[np.argsort(a[:, 0], kind='stable')]
        t_ns = a[:, 0]
        log = {'x': a[:, 1], 'y': a[:, 2], 'z': a[:, 3], 'theta': a[:, 4], 'v': a[:, 5], 'omega': a[:, 6]}
        source = 'odom'
    else:

        w = np.asarray(sorted(rows.wheels), dtype=float)
        t_ns = w[:, 0]
        start = (rows.pose0.get('initial_pose.x', 0.0), rows.pose0.get('initial_pose.y', 0.0),
                 rows.pose0.get('initial_pose.theta', math.pi / 2))
        log = _integrate_wheels((t_ns - t0_ns) * 1e-9, w[:, 1:], config or load_config(), start)
        source = 'wheel_states (integrated)'
    t = (t_ns - t0_ns) * 1e-9
    log['t'] = t
    if rows.torque:
        q = np.asarray(rows.torque, dtype=float)
        log['tau_r'] = _hold((q[:, 0] - t0_ns) * 1e-9, q[:, 1], t)
        log['tau_l'] = _hold((q[:, 0] - t0_ns) * 1e-9, q[:, 2], t)
    if rows.gains:
        g = np.asarray(rows.gains, dtype=float)
        tg = (g[:, 0] - t0_ns) * 1e-9
        log['K_r'] = _hold(tg, g[:, 1], t)
        log['K_l'] = _hold(tg, g[:, 2], t)
    if rows.force:
        f = np.asarray(sorted(rows.force), dtype=float)
        log['F'] = np.interp(t, (f[:, 0] - t0_ns) * 1e-9, f[:, 1])
    return SessionLog(log=log, waypoints=rows.waypoints, t0_ns=int(t0_ns), pose_source=source, topics=found)
