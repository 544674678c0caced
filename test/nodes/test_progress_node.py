"""The progress monitor in the nodes: WARN then ERROR on /diagnostics and guidance_status, hold, reset, exit code."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest

rclpy = pytest.importorskip('rclpy')

from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from test_controller import START, Harness, run_harness  # noqa: E402

from walkassist_ros.control.params import ProgressParams  # noqa: E402
from walkassist_ros.control.progress import MESSAGES, STOP_TEXT  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.checks import yaw_quaternion  # noqa: E402

P = ProgressParams()


@pytest.fixture
def harness() -> Iterator[Harness]:
    yield from run_harness()


def _levels(h: Harness, name: str) -> list[tuple[int, str]]:
    """(level, message) of every publication of status ``name`` on /diagnostics, changes only."""
    seen: list[tuple[int, str]] = []
    for arr in h.diags:
        for st in arr.status:
            if st.name == name:
                item = (st.level[0], st.message)
                if not seen or seen[-1] != item:
                    seen.append(item)
    return seen


def test_a_stall_warns_then_errors_on_diagnostics_and_guidance_status_and_holds(harness: Harness) -> None:
    """Standing on the slope under 10 N: WARN then ERROR ('mpc_controller: progress' and guidance_status), then hold."""
    h = harness
    h.send_route()
    h.v = 0.0
    t0 = h.t
    cmd = None
    while h.t - t0 < P.stall_error + 1.0:
        cmd = h.tick(force=10.0, alpha=0.1)
    assert cmd is not None and len(cmd.position) == 2  # the holding brake: the stopped walker never rolls
    progress = _levels(h, 'mpc_controller: progress')
    levels = [lvl for lvl, _ in progress]
    assert sorted(set(levels)) == [0, 1, 2] and levels == sorted(levels)  # OK, then WARN, then ERROR
    assert (1, MESSAGES['stall']) in progress and progress[-1] == (2, f'{MESSAGES["stall"]}: {STOP_TEXT}')
    status = [(st.level[0], st.message, {k.key: k.value for k in st.values}) for st in h.status]
    levels = [lvl for lvl, _, _ in status]
    first_warn, first_error = levels.index(1), levels.index(2)
    assert 0 < first_warn < first_error and set(levels[first_error:]) == {2}
    assert status[first_warn][1] == MESSAGES['stall'] and status[first_warn][2]['progress'] == 'stall'
    assert status[-1][2]['action'] == 'stalled'
    warned_at, error_at = float(status[first_warn][2]['t']), float(status[first_error][2]['t'])
    assert error_at - warned_at == pytest.approx(P.stall_error - P.stall_warn, abs=0.3)


def test_initialpose_ends_the_stop(harness: Harness) -> None:
    """A new pose on initialpose resets the monitor: the stopped controller guides (starts) again."""
    h = harness
    h.send_route()
    h.v = 0.0
    t0 = h.t
    while h.t - t0 < P.stall_error + 0.5:
        h.tick(force=10.0, alpha=0.1)
    assert h.last_action() == 'stalled' and h.ctl.guidance.progress.stopped is not None
    pub = h.node.create_publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE, topics.CONTROL_QOS)
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = 'odom'
    msg.pose.pose.position.x, msg.pose.pose.position.y = START.x, START.y
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = yaw_quaternion(START.theta)
    pub.publish(msg)
    deadline = h.t + 0.5
    while h.ctl.guidance.progress.stopped is not None and h.t < deadline:
        h.tick(force=10.0, alpha=0.1)
    assert h.ctl.guidance.progress.stopped is None
    for _ in range(60):
        h.tick(force=10.0, alpha=0.1)
    assert h.last_action() == 'start'
    assert _levels(h, 'mpc_controller: progress')[-1][0] == 0


def test_progress_parameters_are_declared_and_validated(harness: Harness) -> None:
    """progress.* are controller parameters with ranges; a bad value or warn > error is refused."""
    from rclpy.parameter import Parameter

    ctl = harness.ctl
    assert ctl.get_parameter('progress.stall_error').value == P.stall_error
    desc = ctl.describe_parameters(['progress.stall_warn'])[0]
    assert desc.floating_point_range and '[s]' in desc.description
    assert not ctl.set_parameters([Parameter('progress.stall_warn', value=9.0)])[0].successful
    assert not ctl.set_parameters([Parameter('progress.on_error', value='ignore')])[0].successful
    assert not ctl.set_parameters([Parameter('progress.min_advance', value=math.nan)])[0].successful
    assert ctl.set_parameters([Parameter('progress.stall_error', value=6.0)])[0].successful
    assert ctl.guidance.progress.params.stall_error == 6.0


def test_walkassist_walk_exits_non_zero_with_the_monitors_message() -> None:
    """Brakes only uphill through the node graph (its own process): ends at the monitor's ERROR, exit 1, its message."""
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, '-m', 'walkassist_ros.cli', 'walk', '--mode', 'passive', '--hardware',
                           'topics', '--no-compare', '--json'], capture_output=True, text=True, timeout=300,
                          check=False)
    assert proc.returncode == 1, proc.stderr[-2000:]
    out = json.loads(proc.stdout)
    assert out['goal_reached'] is False
    assert out['progress']['warned_at'] < out['progress']['error_at']
    assert f'{MESSAGES["held"]}: {STOP_TEXT} (no progress since t = ' in out['message']
    assert out['duration'] < 30.0  # ended at the monitor's ERROR, not at a time limit
    assert 'walkassist walk: goal not reached:' in proc.stderr and MESSAGES['held'] in proc.stderr
