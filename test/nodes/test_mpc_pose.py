"""mpc_controller's pose store: the pose file after a clean and an unclean stop, the resume, /initialpose checks."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped

from walkassist_ros.control.params import RobotParams
from walkassist_ros.nodes.mpc_pose import PoseStore, SavedPose, initial_pose_refusal, resolve_pose_file


class _Diagnostics:
    """Records the statuses set."""

    def __init__(self) -> None:
        self.set_calls: list[tuple[str, bytes, str]] = []

    def set(self, what: str, level: bytes, message: str, values: object = None) -> None:
        self.set_calls.append((what, level, message))


class _Odom:
    """The odometry's pose and wheel positions as the store reads them."""

    x, y, theta, stamp = 1.0, 2.0, 0.5, 3.0
    positions = (10.0, 12.0)


def _store(path: Path, trusted: bool = True) -> tuple[PoseStore, list[tuple[float, float, float]], _Diagnostics]:
    poses: list[tuple[float, float, float]] = []
    diag = _Diagnostics()
    odom: Any = _Odom()
    diagnostics: Any = diag
    store = PoseStore(str(path), trusted, odom, lambda x, y, th: poses.append((x, y, th)), diagnostics)
    return store, poses, diag


def test_a_clean_stop_starts_anew_and_an_unclean_one_awaits_the_resume(tmp_path: Path) -> None:
    """The saved pose is kept unless the file says clean; an unclean file makes the pose unknown."""
    path = tmp_path / 'c.pose.json'
    store, _, _ = _store(path)
    store.save(clean=True)
    again, _, _ = _store(path)
    again.load()
    assert again.ok and again.resume is None
    store.save(clean=False)
    assert json.loads(path.read_text())['positions'] == [10.0, 12.0]
    crashed, _, _ = _store(path)
    crashed.load()
    assert not crashed.ok and crashed.resume == SavedPose(1.0, 2.0, 0.5, (10.0, 12.0))


def test_an_unreadable_pose_file_leaves_the_pose_unknown(tmp_path: Path) -> None:
    """A file that is no JSON: no guidance until a pose is given, the reason names the file."""
    path = tmp_path / 'bad.pose.json'
    path.write_text('{not json', encoding='utf-8')
    store, _, _ = _store(path)
    store.load()
    assert not store.ok and 'unreadable' in store.reason and str(path) in store.reason


def test_the_resume_dead_reckons_an_arc_and_refuses_too_much_motion(tmp_path: Path) -> None:
    """Equal wheel turns move the saved pose straight ahead by r * turn; beyond max_motion it stays unknown."""
    robot = RobotParams()
    store, poses, _ = _store(tmp_path / 'r.pose.json', trusted=False)
    store.resume = SavedPose(0.0, 0.0, 0.0, (0.0, 0.0))
    store.try_resume((1.0, 1.0), robot, 2.0)
    assert poses == [pytest.approx((robot.wheel_radius, 0.0, 0.0))] and store.resume is None
    store.resume = SavedPose(0.0, 0.0, 0.0, (0.0, 0.0))
    store.try_resume((3.0, 3.0), robot, 2.0)
    assert len(poses) == 1 and 'beyond' in store.reason


def test_initialpose_is_refused_in_another_frame_non_finite_or_out_of_range() -> None:
    """Only frame odom (or empty), finite values, |x|, |y| <= 1e4 m and a unit quaternion are taken."""
    msg = PoseWithCovarianceStamped()
    msg.pose.pose.orientation.w = 1.0
    assert initial_pose_refusal(msg, 'odom') is None
    msg.header.frame_id = 'map'
    assert 'frame' in (initial_pose_refusal(msg, 'odom') or '')
    msg.header.frame_id = 'odom'
    msg.pose.pose.position.x = math.nan
    assert initial_pose_refusal(msg, 'odom') == 'initialpose not finite'
    msg.pose.pose.position.x = 2e4
    assert 'out of range' in (initial_pose_refusal(msg, 'odom') or '')


def test_auto_puts_the_pose_file_under_ros_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``auto``: $ROS_HOME/walkassist/<node>.pose.json; a path is taken as it is (~ expanded)."""
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    expected = tmp_path / 'walkassist' / 'ns_mpc_controller.pose.json'
    assert resolve_pose_file('auto', '/ns/mpc_controller') == str(expected)
    assert resolve_pose_file('', '/mpc_controller') == ''
