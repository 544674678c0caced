"""mpc_controller's output messages (nodes/mpc_outputs.py): the bytes of the fills in place equal a fresh build's.

The plan, the odometry and the guidance status are filled through the messages' slots, with
the prediction, the stamps and the covariances in bulk; each is held here, message by message,
to what building it anew with rclpy's constructors and setters (the construction before the
fills in place) serializes to through rclpy (canonical CDR), and to the replay's encoder.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry, Path  # noqa: E402

from walkassist_ros.bag.cdr import canonical  # noqa: E402
from walkassist_ros.bag.encode import canonical_encoder  # noqa: E402
from walkassist_ros.control.guidance import Guidance, GuidanceOutput, Measurement  # noqa: E402
from walkassist_ros.control.odometry import OdometryParams, WheelGyroOdometry  # noqa: E402
from walkassist_ros.control.params import Config  # noqa: E402
from walkassist_ros.control.path import Pose2D  # noqa: E402
from walkassist_ros.control.terrain import CubicSlope, FlatGround, SigmoidSlope, TableSlope, Terrain  # noqa: E402
from walkassist_ros.nodes.checks import to_time_msg, yaw_quaternion  # noqa: E402
from walkassist_ros.nodes.diagnostics import OK, WARN, make_status  # noqa: E402
from walkassist_ros.nodes.mpc_outputs import OdometryOutput, StepOutput  # noqa: E402

START = Pose2D(0.0, 0.0, math.pi / 2)
GOAL = Pose2D(6.0, 6.0, math.pi / 2)
TERRAINS: list[Terrain] = [SigmoidSlope(), FlatGround(), CubicSlope(0.1, 0.02, -0.003, 1e-4, 1.0),
                           TableSlope([(y, 0.3 * math.sin(0.4 * y)) for y in range(-2, 12)])]


def rclpy_bytes(msg: Any, msgtype: str) -> bytes:
    """Canonical CDR of ``msg`` through rclpy's serializer."""
    from rclpy.serialization import serialize_message

    return canonical(serialize_message(msg), msgtype)


class Sent:
    """A publisher that keeps the replay encoder's bytes of each message and rclpy's."""

    def __init__(self, cls: type, msgtype: str) -> None:
        """Encoders of ``cls`` (``msgtype``)."""
        self.encode = canonical_encoder(cls)
        self.msgtype = msgtype
        self.data: list[bytes] = []
        self.messages: list[Any] = []

    def publish(self, msg: Any) -> None:
        """Keep the bytes; the encoder and rclpy agree."""
        data = self.encode(msg)
        assert data == rclpy_bytes(msg, self.msgtype)
        self.data.append(data)
        self.messages.append(msg)


class Quiet:
    """Diagnostics that take every status and publish nothing."""

    def set(self, *args: Any) -> bool:
        """Take the status."""
        return False


def outputs() -> list[GuidanceOutput]:
    """Guidance outputs along a walk that follows its plans: guiding (with plans), starting, released."""
    g = Guidance(Config())
    g.plan_route(START, GOAL)
    out = []
    rng = random.Random(3)
    x, y, theta = START.x, START.y, START.theta
    for k in range(40):
        t = 0.25 * k
        v = 0.0 if k % 13 == 0 else rng.uniform(0.2, 0.4)
        force = 0.0 if k % 17 == 5 else rng.uniform(5.0, 20.0)
        o = g.step(Measurement(t=t, x=x, y=y, theta=theta, v=v, omega=0.0, force=force, slope=0.0))
        out.append(o)
        pred = o.predicted()
        if len(pred['t']) > 1:  # on along the plan
            x, y, theta = (float(np.interp(t + 0.25, pred['t'], pred[key])) for key in ('x', 'y', 'theta'))
    assert sum(bool(o.schedule.pieces) for o in out) > 20
    return out


class Shifted:
    """An output whose prediction is shifted in time by ``dt`` [s] and has NaN at ``bad`` (what _publish_plan reads)."""

    def __init__(self, out: GuidanceOutput, dt: float, bad: list[int]) -> None:
        """Wrap ``out``."""
        self.out, self.dt, self.bad = out, dt, bad
        self.t = out.t + dt

    def predicted(self, samples: int) -> dict[str, np.ndarray]:
        """``out``'s prediction, shifted and spoiled."""
        pred = {k: v.copy() for k, v in self.out.predicted(samples).items()}
        pred['t'] += self.dt
        for i, key in zip(self.bad, ('t', 'x', 'y', 'theta', 'x')):
            pred[key][i % len(pred[key])] = math.nan if i % 2 else math.inf
        return pred


def old_plan(out: Any, terrain: Terrain, samples: int, frame: str) -> bytes:
    """The plan as it was built before the fills in place: np.linspace, setters, fresh messages."""
    pieces = [p for p in out.out.schedule.pieces if p.trajectory is not None] if isinstance(out, Shifted) else \
        [p for p in out.schedule.pieces if p.trajectory is not None]
    path = Path()
    path.header.frame_id = frame
    path.header.stamp = to_time_msg(max(out.t, 0.0))
    if pieces:
        piece = pieces[0]
        ts = np.linspace(max(piece.start - piece.origin, 0.0), piece.trajectory.tf, samples)
        f = piece.trajectory.eval(ts)
        pred = {'t': np.concatenate([piece.origin + ts]), 'x': np.concatenate([f.y1]), 'y': np.concatenate([f.y2]),
                'theta': np.concatenate([np.arctan2(f.y2d, f.y1d)])}
        if isinstance(out, Shifted):
            pred['t'] = pred['t'] + out.dt
            for i, key in zip(out.bad, ('t', 'x', 'y', 'theta', 'x')):
                pred[key][i % len(pred[key])] = math.nan if i % 2 else math.inf
        for t, x, y, th in zip(pred['t'].tolist(), pred['x'].tolist(), pred['y'].tolist(), pred['theta'].tolist()):
            if not all(map(math.isfinite, (t, x, y, th))):
                continue
            ps = PoseStamped()
            ps.header.frame_id = frame
            ps.header.stamp.sec, ps.header.stamp.nanosec = divmod(round(max(t, 0.0) * 1e9), 1_000_000_000)
            ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = x, y, float(terrain.eval_scalar(y)[0])
            q = ps.pose.orientation
            q.x, q.y, q.z, q.w = yaw_quaternion(th)
            path.poses.append(ps)
    return rclpy_bytes(path, 'nav_msgs/msg/Path')


@pytest.mark.parametrize('terrain', TERRAINS, ids=lambda t: type(t).__name__)
def test_the_plan_is_the_fresh_builds_byte_for_byte(terrain: Terrain) -> None:
    """Each plan (poses reused and filled in bulk) serializes as a fresh Path built with setters, every time."""
    status, plan = Sent(DiagnosticStatus, 'diagnostic_msgs/msg/DiagnosticStatus'), Sent(Path, 'nav_msgs/msg/Path')
    path = Path()
    path.header.frame_id = 'w/odom'
    step = StepOutput('mpc_controller', status, plan, path, 'w/odom', Quiet())  # type: ignore[arg-type]
    expected = []
    rng = random.Random(5)
    for out in outputs():
        if not out.schedule.pieces:
            continue
        for samples in (20, 3):
            cases: list[Any] = [out, Shifted(out, -out.t - 0.1, []), Shifted(out, 0.0, rng.sample(range(20), 3))]
            for case in cases:
                step._publish_plan(case, terrain, samples)  # noqa: SLF001
                expected.append(old_plan(case, terrain, samples, 'w/odom'))
    assert plan.data == expected
    assert len({len(d) for d in plan.data}) > 2  # fewer poses than before, and more again


def old_status(name: str, level: bytes, message: str, values: dict[str, Any], hardware_id: str = '') -> Any:
    """make_status as it was: the constructors."""
    kvs = [KeyValue(key=str(k), value=f'{v:.6g}' if isinstance(v, float) else str(v)) for k, v in values.items()]
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id, values=kvs)


def test_make_status_equals_the_constructors() -> None:
    """make_status (slots filled) gives the message the constructors give: equal, the same bytes, the same repr."""
    rng = random.Random(9)
    specials = [math.nan, math.inf, -math.inf, -0.0, 0.0, 1e-300, 5e-324, 123456.5, True, False, None, 3, -7, 'text',
                np.float64(2.5), np.int64(4), (1, 2)]
    for k in range(200):
        values = {f'k{i}': rng.choice(specials + [rng.uniform(-1e6, 1e6), rng.lognormvariate(0, 20)])
                  for i in range(rng.randrange(25))}
        args = (f'node: what {k}', rng.choice([OK, WARN]), 'a message äö', values, 'walker' if k % 2 else '')
        ours, old = make_status(*args), old_status(*args)
        assert ours == old and repr(ours) == repr(old)
        assert canonical_encoder(DiagnosticStatus)(ours) == rclpy_bytes(old, 'diagnostic_msgs/msg/DiagnosticStatus')
    assert make_status('n', OK, 'm').values == []


def test_each_step_status_and_plan_go_out_in_order() -> None:
    """StepOutput.publish: its status (the encoder and rclpy agree), then the plan of a step that has one."""
    status, plan = Sent(DiagnosticStatus, 'diagnostic_msgs/msg/DiagnosticStatus'), Sent(Path, 'nav_msgs/msg/Path')
    path = Path()
    step = StepOutput('mpc_controller', status, plan, path, 'odom', Quiet())  # type: ignore[arg-type]
    outs = outputs()
    cfg = Config()
    for out in outs:
        step.publish(out, cfg.mode, 70.0, 71.5, TERRAINS[0], 20)
    assert len(status.data) == len(outs) and len(plan.data) == sum(bool(o.schedule.pieces) for o in outs)
    kv = {k.key: k.value for k in status.messages[-1].values}
    assert kv['mass'] == '70' and kv['mass_estimate'] == '71.5' and kv['t'] == f'{outs[-1].t:.6g}'


class Estimate:
    """What OdometryOutput reads of a WheelGyroOdometry, with chosen values."""

    def __init__(self, rng: random.Random) -> None:
        """Random pose, twist and covariance (signed zeros off the diagonal among them)."""
        pick = [0.0, -0.0, 1e-12, -3.5e-7, rng.uniform(-1, 1), rng.uniform(-1e-3, 1e-3)]
        self.x, self.y, self.z = rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-1, 1)
        self.theta, self.v, self.omega = rng.uniform(-4, 4), rng.choice([0.0, rng.uniform(-1, 1)]), rng.uniform(-1, 1)
        c = [[rng.choice(pick) for _ in range(3)] for _ in range(3)]
        self._cov = np.array([[abs(c[i][j]) if i == j else c[min(i, j)][max(i, j)] for j in range(3)]
                              for i in range(3)])
        self._var = (rng.uniform(0, 1e-3), rng.choice([0.0, rng.uniform(0, 1e-2)]))

    def pose_covariance(self) -> np.ndarray:
        """3x3 (x, y, theta), symmetric."""
        return self._cov.copy()

    def pose_covariance_upper(self) -> tuple[float, ...]:
        """Its upper triangle."""
        return tuple(float(self._cov[i, j]) for i in range(3) for j in range(i, 3))

    def twist_variances(self, v_std: float) -> tuple[float, float]:
        """(v, omega) variances."""
        return self._var[0] + v_std * v_std, self._var[1]


def old_odometry(stamp: Any, o: Estimate, terrain: Terrain, v_std: float) -> bytes:
    """The odometry as it was built: covariance lists set through the setters."""
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
    msg.header.stamp = stamp
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = o.x, o.y, o.z
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = yaw_quaternion(o.theta)
    p3 = o.pose_covariance().tolist()
    z1 = terrain.eval_scalar(o.y)[1]
    cov = [0.0] * 36
    for i, row in enumerate((0, 1, 5)):
        for j, col in enumerate((0, 1, 5)):
            cov[6 * row + col] = p3[i][j] + (1e-6 if i == j else 0.0)
    cov[14] = cov[7] * z1 * z1 + 1e-6
    cov[21] = cov[28] = 1e6
    msg.pose.covariance = cov
    msg.twist.twist.linear.x = o.v
    msg.twist.twist.angular.z = o.omega
    var_v, var_w = o.twist_variances(v_std)
    tcov = [0.0] * 36
    tcov[0] = var_v
    tcov[7] = tcov[14] = 1e-6
    tcov[21] = tcov[28] = 1e6
    tcov[35] = var_w
    msg.twist.covariance = tcov
    return rclpy_bytes(msg, 'nav_msgs/msg/Odometry')


@pytest.mark.parametrize('terrain', TERRAINS, ids=lambda t: type(t).__name__)
def test_the_odometry_is_the_fresh_builds_byte_for_byte(terrain: Terrain) -> None:
    """Odometry filled in place (covariances in bulk) serializes as one built anew with setters and lists."""
    sent = Sent(Odometry, 'nav_msgs/msg/Odometry')
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
    out = OdometryOutput(sent, msg, None, Quiet())  # type: ignore[arg-type]
    rng = random.Random(11)
    expected = []
    for k in range(300):
        o, stamp, v_std = Estimate(rng), to_time_msg(0.005 * k), rng.choice([0.0, 0.01, 0.3])
        out.publish(stamp, o, terrain, v_std)  # type: ignore[arg-type]
        expected.append(old_odometry(stamp, o, terrain, v_std))
    params = OdometryParams(wheel_radius=0.1, half_track=0.3)
    for odo in (WheelGyroOdometry(params, terrain, 0.5, 0.2, 1.0),  # the 4x4 P and the 6x6 (O12)
                WheelGyroOdometry(replace(params, wheel_radius_stddev=1e-3), terrain, 0.5, 0.2, 1.0)):
        for k in range(1, 200):
            t = 0.005 * k
            odo.update(t, (3.0 * t + 0.1 * math.sin(t), 2.9 * t), (3.0, 2.9))
            if k % 7 == 0:
                out.publish(to_time_msg(t), odo, terrain, 0.01)
                expected.append(old_odometry(to_time_msg(t), odo, terrain, 0.01))  # type: ignore[arg-type]
    assert sent.data == expected
