"""``walkassist calibrate``: wheel radius and half track from recorded sessions, written as a parameter file.

A session is a bag (rosbag2 MCAP, as ``walkassist walk --record``, ``walkassist record`` or the
recorder node write it) with ``wheel_states`` (sensor_msgs/JointState: the encoder positions
[rad] of wheel_right and wheel_left, header stamps) and either

- a ground-truth track: ``ground_truth`` (nav_msgs/Odometry, mock_hardware's with
  ``ground_truth:=true``) or a motion-capture topic (nav_msgs/Odometry,
  geometry_msgs/PoseStamped or PoseWithCovarianceStamped) named by ``truth_topic``; the rows
  are the intervals of samples ``segment`` s apart (control/calibration.py, C1-C3), or
- the session's start and end poses as measured on the floor (UMBmark: a straight run, turns
  on the spot; :func:`pose_bag_equations`).

The estimate (C4) and its uncertainty (C5) go into a ROS 2 parameter file: the base
parameter file's values with robot.wheel_radius and robot.half_track replaced, and
``odom.wheel_radius_std`` and ``odom.half_track_std`` for mpc_controller (O12: the odometry's
covariance grows with them). :func:`write_session` records a simulated session
(sim/calibration_session.py) as such a bag. Bad input raises ReaderError (no such topic,
corrupt bag: bag/errors.py) or CalibrationError (no positions, too short, no turns).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from walkassist_ros.control.calibration import Calibration, Equations, pose_equations, track_equations, unwrap_positions
from walkassist_ros.control.errors import CalibrationError
from walkassist_ros.control.params import DEFAULT_CONFIG
from walkassist_ros.rosparams import node_parameters, parse_file
from walkassist_ros.sim.odometry import OdometrySensors

__all__ = ['TRUTH_TYPES', 'SessionData', 'bag_equations', 'calibrated_parameters', 'pose_bag_equations',
           'read_session', 'write_parameter_file', 'write_session']

FloatArray = npt.NDArray[np.float64]

#: Message types a ground-truth topic may have.
TRUTH_TYPES = ('nav_msgs/msg/Odometry', 'geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/PoseWithCovarianceStamped')
#: Wheel joint names, in the order of every JointState of the walker (nodes/topics.py).
_WHEELS = ('wheel_right', 'wheel_left')


@dataclass(frozen=True)
class SessionData:
    """A session read from a bag: wheel stamps [s], positions and speeds (n, 2) [rad, rad/s], truth (m, 4) [m, rad]."""

    path: str
    wheel_t: FloatArray
    positions: FloatArray
    speeds: FloatArray | None
    truth_t: FloatArray
    truth: FloatArray


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _stamp(header: Any) -> float:
    return int(header.stamp.sec) + int(header.stamp.nanosec) * 1e-9


def _normal(msgtype: str) -> str:
    from walkassist_ros.bag.msgdefs import normalize_type

    try:
        return normalize_type(msgtype)
    except Exception:  # noqa: BLE001 - a type name normalize_type does not know is simply another type
        return msgtype


def _wheel_columns(path: str, names: Sequence[str]) -> tuple[int, int]:
    if not names:
        return 0, 1
    names = list(names)
    if all(n in names for n in _WHEELS):
        return names.index(_WHEELS[0]), names.index(_WHEELS[1])
    msg = f'{path}: wheel_states names {names}, expected {list(_WHEELS)}'
    raise CalibrationError(msg)


def read_session(path: str | os.PathLike[str], truth_topic: str | None = 'ground_truth') -> SessionData:
    """The wheel positions and (``truth_topic`` not None) the ground truth of the bag at ``path``.

    Raises ReaderError for a bag that cannot be read or lacks a topic, CalibrationError for
    wheel_states without positions, non-finite values, or a truth topic of another type.
    """
    from walkassist_ros.bag.reader import Reader
    from walkassist_ros.session.series import find_topics

    with Reader(path) as reader:
        where = str(reader.path)
        wanted = ['wheel_states'] + ([truth_topic] if truth_topic else [])
        found, _ = find_topics(reader.topics, wanted, required=wanted, path=where, purpose='calibration')
        truth_name = found.get(truth_topic) if truth_topic else None
        if truth_name is not None and _normal(reader.topics[truth_name].type) not in TRUTH_TYPES:
            msg = (f'{where}: topic {truth_name} has type {reader.topics[truth_name].type}; a ground truth is '
                   f'one of {", ".join(TRUTH_TYPES)}')
            raise CalibrationError(msg)
        wheel_t: list[float] = []
        pos: list[tuple[float, float]] = []
        spd: list[tuple[float, float]] = []
        truth_t: list[float] = []
        truth: list[tuple[float, float, float, float]] = []
        cols: tuple[int, int] | None = None
        no_position = 0
        for m in reader.messages(found.values()):
            msg = reader.deserialize(m)
            if m.topic == found['wheel_states']:
                cols = cols or _wheel_columns(where, list(msg.name))
                if len(msg.position) <= max(cols):
                    no_position += 1
                    continue
                p = (float(msg.position[cols[0]]), float(msg.position[cols[1]]))
                t = _stamp(msg.header)
                if not (math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(t)):
                    raise CalibrationError(f'{where}: wheel_states at {t:.9g} s holds non-finite positions {p}')
                wheel_t.append(t)
                pos.append(p)
                v = (float(msg.velocity[cols[0]]), float(msg.velocity[cols[1]])) if len(msg.velocity) > max(cols) \
                    else (math.nan, math.nan)
                spd.append(v)
            else:
                pose = msg.pose.pose if hasattr(msg.pose, 'pose') else msg.pose
                row = (float(pose.position.x), float(pose.position.y), float(pose.position.z), _yaw(pose.orientation))
                t = _stamp(msg.header)
                if not all(math.isfinite(v) for v in (*row, t)):
                    raise CalibrationError(f'{where}: {truth_name} at {t:.9g} s holds a non-finite pose {row}')
                truth_t.append(t)
                truth.append(row)
    if not pos:
        why = (f'{no_position} wheel_states messages carry no positions' if no_position
               else 'wheel_states holds no messages')
        msg = f'{where}: {why}; the calibration needs the encoder positions (JointState.position)'
        raise CalibrationError(msg)
    speeds = np.asarray(spd, dtype=float)
    return SessionData(where, np.asarray(wheel_t), np.asarray(pos, dtype=float),
                       speeds if np.all(np.isfinite(speeds)) else None,
                       np.asarray(truth_t), np.asarray(truth, dtype=float).reshape(-1, 4))


def bag_equations(path: str | os.PathLike[str], *, truth_topic: str = 'ground_truth', segment: float = 0.5,
                  distance_std: float = 0.0, turn_std: float = 0.0) -> Equations:
    """The rows (C1)-(C3) of the bag's wheel positions against its ground-truth track (``segment`` [s] apart)."""
    s = read_session(path, truth_topic)
    inside = (s.truth_t >= s.wheel_t.min()) & (s.truth_t <= s.wheel_t.max())
    if int(np.count_nonzero(inside)) < 2:
        msg = (f'{s.path}: {int(np.count_nonzero(inside))} {truth_topic} samples within the wheel_states span '
               f'({s.wheel_t.min():.3f}-{s.wheel_t.max():.3f} s); the track needs at least two')
        raise CalibrationError(msg)
    speeds = None if s.speeds is None else (s.speeds[:, 0], s.speeds[:, 1])
    return track_equations(s.wheel_t, s.positions[:, 0], s.positions[:, 1], s.truth_t, *s.truth.T,
                           segment=segment, speeds=speeds, distance_std=distance_std, turn_std=turn_std)


def pose_bag_equations(path: str | os.PathLike[str], start: tuple[float, float, float],
                       end: tuple[float, float, float], model_radius: float, model_half_track: float, *,
                       distance_std: float, turn_std: float) -> Equations:
    """The rows of a bag whose start and end poses (x [m], y [m], theta [rad]) were measured on the floor."""
    s = read_session(path, None)
    order = np.argsort(s.wheel_t, kind='stable')
    t = s.wheel_t[order]
    sp = None if s.speeds is None else s.speeds[order]
    phi_r = unwrap_positions(t, s.positions[order, 0], None if sp is None else sp[:, 0])
    phi_l = unwrap_positions(t, s.positions[order, 1], None if sp is None else sp[:, 1])
    # the measured poses give the pose difference of each measurement twice (both ends)
    return pose_equations(phi_r, phi_l, start, end, model_radius, model_half_track,
                          distance_std=math.sqrt(2.0) * distance_std, turn_std=math.sqrt(2.0) * turn_std)


def write_session(session: Any, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Record a simulated session (sim/calibration_session.Session) as a bag of wheel_states and ground_truth."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from walkassist_ros.bag.writer import Writer
    from walkassist_ros.nodes import topics
    from walkassist_ros.nodes.checks import yaw_quaternion

    wheels, truth = f'/{topics.WHEEL_STATES}', f'/{topics.GROUND_TRUTH}'
    with Writer(path, overwrite=overwrite) as writer:
        writer.add_topic(wheels, 'sensor_msgs/msg/JointState', [topics.CONTROL_QOS])
        if len(session.truth_ns):
            writer.add_topic(truth, 'nav_msgs/msg/Odometry', [topics.CONTROL_QOS])
        js = JointState()
        js.name = list(topics.WHEEL_NAMES)
        odom = Odometry()
        odom.header.frame_id = topics.FRAME_ODOM
        odom.child_frame_id = topics.FRAME_BASE
        k_truth = 0
        n_truth = len(session.truth_ns)
        for k, ns in enumerate(session.wheel_ns.tolist()):
            while k_truth < n_truth and int(session.truth_ns[k_truth]) <= ns:
                tn = int(session.truth_ns[k_truth])
                odom.header.stamp.sec, odom.header.stamp.nanosec = divmod(tn, 1_000_000_000)
                x, y, z, th = (float(v) for v in session.truth[k_truth])
                p = odom.pose.pose
                p.position.x, p.position.y, p.position.z = x, y, z
                p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = yaw_quaternion(th)
                odom.twist.twist.linear.x, odom.twist.twist.angular.z = (float(v) for v in session.truth_twist[k_truth])
                writer.write_message(truth, odom, tn)
                k_truth += 1
            js.header.stamp.sec, js.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            js.position = [float(v) for v in session.positions[k]]
            js.velocity = [float(v) for v in session.speeds[k]]
            js.effort = [0.0, 0.0]
            writer.write_message(wheels, js, ns)
    return Path(path)


def calibrated_parameters(calibration: Calibration) -> dict[str, dict[str, Any]]:
    """The parameters the calibration sets, by section: robot geometry for every node, odom.* for mpc_controller."""
    return {
        '/**': {'robot.wheel_radius': calibration.wheel_radius, 'robot.half_track': calibration.half_track},
        'mpc_controller': {'odom.wheel_radius_std': calibration.wheel_radius_std,
                           'odom.half_track_std': calibration.half_track_std},
    }


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        return text if any(c in text for c in '.en') else f'{text}.0'  # 1.0, 1e-06, nan, inf stay floats
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_yaml_value(v) for v in value) + ']'
    msg = f'cannot write parameter value {value!r} ({type(value).__name__})'
    raise CalibrationError(msg)


def _nest(values: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in values.items():
        node = out
        *parents, leaf = name.split('.')
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def _emit(tree: Mapping[str, Any], indent: int, lines: list[str]) -> None:
    for key, value in tree.items():
        if isinstance(value, dict):
            lines.append(f'{" " * indent}{key}:')
            _emit(value, indent + 2, lines)
        else:
            lines.append(f'{" " * indent}{key}: {_yaml_value(value)}')


def write_parameter_file(calibration: Calibration, path: str | os.PathLike[str], *, base: Path | None = None,
                         comment: Sequence[str] = ()) -> Path:
    """The base parameter file's sections with the calibrated values set, as a ROS 2 parameter file at ``path``.

    ``base`` (default: the package's config/walkassist.yaml) is read with ROS's own parser; its
    sections are written back in order (values only, its comments are not kept), the
    calibrated robot.wheel_radius and robot.half_track replacing the base's in every section
    that sets them and in ``/**``, odom.wheel_radius_std and odom.half_track_std in a
    ``mpc_controller`` section. A relative terrain.file of the base stays relative to the base.
    """
    base = Path(base) if base is not None else DEFAULT_CONFIG
    out = Path(path)
    sections = [(name, dict(values)) for name, values in parse_file(base)]
    for name, values in sections:
        if values.get('terrain.file') and not Path(values['terrain.file']).is_absolute():
            values['terrain.file'] = str((base.parent / values['terrain.file']).resolve())
    updates = calibrated_parameters(calibration)
    robot = updates['/**']
    seen = set()
    for name, values in sections:
        for key in robot:
            if key in values:
                values[key] = robot[key]
        if name in updates:
            values.update(updates[name])
            seen.add(name)
    for name, values in updates.items():
        if name not in seen:
            sections.append((name, dict(values)))
    lines = [f'# {line}' for line in comment]
    for name, values in sections:
        lines.append(f'{name}:')
        lines.append('  ros__parameters:')
        _emit(_nest(values), 4, lines)
    out.write_text('\n'.join(lines) + '\n', encoding='utf-8')
    return out


#: The routes of issue 14's Done-when: the S-shaped, the turn-around and the five random routes (sim/trials.py).
CHECK_ROUTES = ('s_shape', 'turn_around', 'random_0', 'random_1', 'random_2', 'random_3', 'random_4')


def odometry_sensors(path: str | os.PathLike[str] | None, *, gyro_noise: float = 0.0,
                     use_gyro: bool | None = None) -> Any:
    """The simulated odometry's sensors (sim/odometry.OdometrySensors) as mpc_controller's odom.* in ``path`` set them.

    odom.encoder_counts, odom.gyro, odom.wheel_radius_std and odom.half_track_std of the
    file's mpc_controller sections (the node's defaults where it sets none); ``gyro_noise``
    [rad/s] per reading of the simulated gyro; ``use_gyro`` overrides odom.gyro.
    """
    from walkassist_ros.nodes.mpc_controller import NODE_SPECS

    values = {s.name: s.default for s in NODE_SPECS}
    if path is not None:
        values.update(node_parameters(parse_file(path), 'mpc_controller'))
    return OdometrySensors(encoder_counts=int(values['odom.encoder_counts']), gyro_noise=gyro_noise,
                           use_gyro=bool(values['odom.gyro']) if use_gyro is None else use_gyro,
                           wheel_radius_std=float(values['odom.wheel_radius_std']),
                           half_track_std=float(values['odom.half_track_std']))


def check_routes(model: Any, plant: Any, sensors: Any, names: Sequence[str] = CHECK_ROUTES) -> list[dict[str, Any]]:
    """Walk ``names`` (sim/trials.py) in the simulator with odometry, the controller's ``model`` (a Config).

    ``plant`` (RobotParams) is the true walker, ``sensors`` (OdometrySensors) the odometry's.
    Returns per route: name, goal_reached, the true and the believed end errors [m] (position)
    and the odometry's final position 1-sigma [m] (sqrt(var x + var y)).
    """
    from walkassist_ros.sim.trials import TRIAL_ROUTES
    from walkassist_ros.sim.walk import SimOptions, run_walk

    rows = []
    for name in names:
        res = run_walk(TRIAL_ROUTES[name], model, SimOptions(pose='odometry', odometry=sensors), plant_robot=plant)
        e, b, o = res.final_error, res.believed_error or {}, res.odometry or {}
        rows.append({'route': name, 'goal_reached': res.goal_reached, 'true_error': math.hypot(e['x'], e['y']),
                     'true_heading_error': e['theta'], 'believed_error': math.hypot(b['x'], b['y']),
                     'sigma': math.hypot(o.get('sigma_x', 0.0), o.get('sigma_y', 0.0)),
                     'distance': o.get('distance', 0.0)})
    return rows
