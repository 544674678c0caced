"""mpc_controller under hostile and unlucky inputs: the findings of the safety-envelope issue, one test each."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path as FsPath

import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from test_controller import CFG, DT, START, Harness, R, _level, run_harness  # noqa: E402

from walkassist_ros.control.law import gravity_torque  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.checks import to_time_msg, yaw_quaternion  # noqa: E402
from walkassist_ros.nodes.diagnostics import ERROR, OK  # noqa: E402


class SafetyHarness(Harness):
    """The controller harness with wheel positions, raw wheel samples and initialpose."""

    def __init__(self, ctx: rclpy.context.Context, overrides: list[Parameter] | None = None) -> None:
        super().__init__(ctx, overrides)
        self.initial = self.node.create_publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE, topics.CONTROL_QOS)
        self.positions = [0.0, 0.0]
        publish = self.wheels.publish

        def with_positions(msg: JointState) -> None:
            if not msg.position:
                msg.position = list(self.positions)
            publish(msg)

        self.wheels.publish = with_positions  # type: ignore[method-assign]

    def raw_wheels(self, stamp: float, w: tuple[float, float]) -> None:
        """Publish one wheel_states sample stamped ``stamp`` [s] (not the harness's time) and spin a little."""
        js = JointState()
        js.header.stamp = to_time_msg(stamp)
        js.name = list(topics.WHEEL_NAMES)
        js.velocity = list(w)
        js.position = list(self.positions)
        self.wheels.publish(js)
        end = time.monotonic() + 0.05
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)

    def tick(self, **kw: object) -> JointState | None:  # type: ignore[override]
        """Harness.tick with the wheel positions advancing with the wheel speeds."""
        w = kw.get('w') or (self.v / R, self.v / R)
        self.positions = [p + wi * DT for p, wi in zip(self.positions, w)]  # type: ignore[union-attr]
        return super().tick(**kw)  # type: ignore[arg-type]

    def set_initial_pose(self, x: float, y: float, theta: float, frame: str = 'odom') -> None:
        msg = PoseWithCovarianceStamped()
        msg.header.stamp = to_time_msg(self.t)
        msg.header.frame_id = frame
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        q = msg.pose.pose.orientation
        q.x, q.y, q.z, q.w = yaw_quaternion(theta)
        self.initial.publish(msg)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.005)


def _harness(overrides: list[Parameter] | None = None) -> Iterator[SafetyHarness]:
    yield from run_harness(SafetyHarness, overrides)  # type: ignore[misc]


@pytest.fixture
def harness() -> Iterator[SafetyHarness]:
    yield from _harness()


def _guiding(h: SafetyHarness) -> None:
    h.send_route()
    h.v = 0.3
    for _ in range(60):
        h.tick()
    assert h.last_action() == 'guide'


def _dissipative(cmd: JointState, w: float) -> bool:
    """On flat ground every torque brakes: tau * w <= 0 for both wheels."""
    return all(tau * w <= 1e-12 for tau in cmd.effort)


# -- inputs in time order ------------------------------------------------------------------------------

def test_future_sample_never_decides_a_torque(harness: SafetyHarness) -> None:
    """A sample stamped 90 ms ahead with -40 rad/s is refused; the next real samples brake as usual."""
    _guiding(harness)
    harness.raw_wheels(harness.t + 0.09, (-40.0, -40.0))
    cmds = [harness.tick() for _ in range(25)]
    w = harness.v / R
    assert all(c is not None and _dissipative(c, w) for c in cmds), [list(c.effort) for c in cmds if c]
    assert harness.ctl.pose[1] > 0.0


def test_implausible_speed_jump_is_refused(harness: SafetyHarness) -> None:
    """A sample within the future tolerance but with an impossible speed jump is refused too."""
    _guiding(harness)
    harness.raw_wheels(harness.t + 0.004, (-40.0, -40.0))
    assert _level(ERROR) == harness.diag('wheel_states')[0]
    assert 'implausible' in harness.diag('wheel_states')[1]
    cmds = [harness.tick() for _ in range(10)]
    assert all(c is not None and _dissipative(c, harness.v / R) for c in cmds)


def test_future_tolerance_is_its_own_parameter() -> None:
    """max_future bounds the future, independent of a larger max_age."""
    for h in _harness([Parameter('max_age.wheel_states', value=1.0)]):
        _guiding(h)
        h.raw_wheels(h.t + 0.09, (-40.0, -40.0))
        level, text = h.diag('wheel_states')
        assert level == _level(ERROR) and 'future' in text


# -- a controller that cannot crash or freeze ---------------------------------------------------------

def test_exception_in_a_callback_gives_the_safe_state_and_the_node_goes_on(harness: SafetyHarness,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A bug in the guidance step: ERROR diagnostic, brake and hold, the node keeps answering."""
    _guiding(harness)

    def broken(m: object) -> object:
        raise ZeroDivisionError('a bug')

    monkeypatch.setattr(harness.ctl.guidance, 'step', broken)
    cmds = [harness.tick() for _ in range(int(2 * CFG.guidance.period / DT))]
    assert all(c is not None for c in cmds), 'the controller stopped answering'
    level, text = harness.diag('internal')
    assert level == _level(ERROR) and 'ZeroDivisionError' in text
    assert any(len(c.position) == 2 for c in cmds), 'no hold after the failure'
    assert all(_dissipative(c, harness.v / R) for c in cmds)
    monkeypatch.undo()
    for _ in range(int(2 * CFG.guidance.period / DT)):
        harness.tick()
    assert harness.diag('internal')[0] == _level(OK)
    assert harness.last_action() == 'guide'


def test_route_far_away_never_gives_a_non_finite_torque(harness: SafetyHarness) -> None:
    """A route at x = 1e300 (passed by an old planner): torques stay finite and the node answers."""
    harness.v = 0.3
    msg = Path()
    msg.header.frame_id = 'odom'
    ps = PoseStamped()
    ps.pose.position.x, ps.pose.position.y = 1e300, 6.0
    ps.pose.orientation.w = 1.0
    msg.poses = [ps]
    harness.route.publish(msg)
    cmds = [harness.tick() for _ in range(int(3 * CFG.guidance.period / DT))]
    assert all(c is not None for c in cmds)
    assert all(math.isfinite(tau) for c in cmds for tau in c.effort)


# -- no guidance from an unknown pose -------------------------------------------------------------------

def test_untrusted_initial_pose_waits_for_initialpose() -> None:
    """initial_pose.trusted false: brake and hold, ERROR 'pose', until a pose arrives on initialpose."""
    for h in _harness([Parameter('initial_pose.trusted', value=False)]):
        h.send_route()
        h.v = 0.3
        for _ in range(60):
            h.tick()
        assert h.last_action() == 'invalid'
        assert h.diag('pose')[0] == _level(ERROR)
        h.set_initial_pose(0.3, 0.0, math.pi / 2, frame='map')  # wrong frame: refused
        assert h.diag('pose')[0] == _level(ERROR)
        h.set_initial_pose(START.x, START.y, START.theta)
        for _ in range(60):
            h.tick()
        assert h.diag('pose')[0] == _level(OK)
        assert h.last_action() == 'guide'


def _crash_and_restart(tmp_path: FsPath, moved: float) -> tuple[tuple[float, float, float], SafetyHarness,
                                                                Iterator[SafetyHarness]]:
    """Walk, 'SIGKILL' the controller (no clean stop), start a new one; the wheels turned by ``moved`` rad."""
    pose_file = tmp_path / 'pose.json'
    params = [Parameter('pose_file', value=str(pose_file))]
    gen = _harness(params)
    first = next(gen)
    _guiding(first)
    for _ in range(60):
        first.tick()
    record = json.loads(pose_file.read_text())
    assert record['clean'] is False
    before = (record['x'], record['y'], record['theta'])
    first.ctl._poses.path = ''  # noqa: SLF001 - what a killed process cannot do: mark the file clean
    t = first.t
    gen.close()
    second = _harness(params)
    h = next(second)
    h.positions = [record['positions'][0] + moved, record['positions'][1] + moved]
    h.t = t
    return before, h, second


def test_restart_after_a_crash_resumes_from_the_pose_file(tmp_path: FsPath) -> None:
    """After an unclean stop the controller resumes from the saved pose when the wheels agree."""
    before, h, gen = _crash_and_restart(tmp_path, moved=0.1)
    try:
        assert h.ctl.diagnostics.level('pose') == ERROR
        h.tick(w=(0.0, 0.0))
        x, y, _ = h.ctl.pose
        assert h.diag('pose')[0] == _level(OK)
        assert math.hypot(x - before[0], y - before[1]) < 0.05  # the saved pose plus 0.1 rad of wheel turn
        assert y > before[1] - 0.02
    finally:
        gen.close()


def test_restart_after_a_crash_with_the_walker_moved_refuses_to_guide(tmp_path: FsPath) -> None:
    """Wheels turned far since the saved pose: pose unknown, no guidance, until initialpose."""
    _, h, gen = _crash_and_restart(tmp_path, moved=50.0)
    try:
        h.send_route()
        h.v = 0.0
        for _ in range(80):
            h.tick()
        assert h.diag('pose')[0] == _level(ERROR)
        assert h.last_action() == 'invalid'
        assert not any(kv.key == 'goal_reached' and kv.value == 'True' for kv in h.status[-1].values)
    finally:
        gen.close()


# -- holds on a slope release without rollback --------------------------------------------------------------

@pytest.fixture
def standing_harness() -> Iterator[SafetyHarness]:
    """The harness with the progress monitor reporting only: its wheels stand under the 10 N push by design."""
    yield from _harness([Parameter('progress.on_error', value='report')])


def test_hold_after_imu_fault_releases_only_with_full_compensation(standing_harness: SafetyHarness) -> None:
    """Standing on a slope through 5 s of NaN imu: the brake lets go only once gravity compensation is back."""
    harness = standing_harness
    alpha = 0.12
    harness.send_route()
    harness.v = 0.0
    for _ in range(40):
        harness.tick(alpha=alpha, w=(0.0, 0.0))
    for _ in range(int(5.0 / DT / 10)):
        for _ in range(10):
            harness.t += DT
        harness.tick(alpha=alpha, w=(0.0, 0.0), imu=False)
    cmds = [harness.tick(alpha=alpha, w=(0.0, 0.0)) for _ in range(int(1.5 / DT))]
    need = gravity_torque(harness.ctl.pose[2], alpha, CFG.robot)
    released = [c for c in cmds if c is not None and not c.position]
    assert released, 'never released'
    first = released[0]
    assert first.effort[0] == pytest.approx(need, rel=0.02), (first.effort, need)


# -- at the goal the walker brakes to a standstill and holds ----------------------------------------------

def test_at_the_goal_the_walker_brakes_harder_than_release_and_holds(harness: SafetyHarness) -> None:
    """GOAL: braking against the push, not release_gain; the holding brake once standing."""
    harness.send_route()
    harness.ctl.guidance.goal_reached = True
    harness.v = 0.15
    cmds = [harness.tick(force=10.0) for _ in range(int(2 * CFG.guidance.period / DT))]
    assert harness.last_action() == 'goal'
    w = harness.v / R
    assert -cmds[-1].effort[0] > 1.2 * CFG.guidance.release_gain * w
    harness.v = 0.001
    cmds = [harness.tick(force=10.0) for _ in range(5)]
    assert all(len(c.position) == 2 for c in cmds)


# -- diagnostics stay readable under faults ------------------------------------------------------------------

def test_stale_inputs_give_one_stable_message(harness: SafetyHarness) -> None:
    """Every force message arrives stale, each by another age: one message text, not one per age."""
    _guiding(harness)
    for k in range(80):
        f = WrenchStamped()
        f.header.stamp = to_time_msg(harness.t - 0.2 - 0.001 * k)
        f.wrench.force.x = 10.0
        harness.force.publish(f)
        harness.tick(force=None)
    end = time.monotonic() + 0.2
    while time.monotonic() < end:
        harness.ex.spin_once(timeout_sec=0.005)
    texts = {st.message for arr in harness.diags for st in arr.status if st.name == 'mpc_controller: user_force'}
    assert len([t for t in texts if 'stale' in t]) == 1, texts
    published = harness.ctl.diagnostics.published
    assert published < 80, published
