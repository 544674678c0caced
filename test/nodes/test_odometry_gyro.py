"""Odometry at topic level (issue 16): encoder positions, the heading aided by the imu's yaw rate.

The topic-level mock publishes the gyro's yaw rate in ``imu`` (angular_velocity.z); the
controller fuses it with the wheels (control/odometry.py). With the plant's half track 3 %
longer than the controller's model (``plant.half_track_scale``), the wheels over-read every
turn by 3 %: on the turn-around route (3 pi / 2 of turning) wheel odometry alone ends 0.14
rad off in heading and 0.56 m off in position. With a gyro (MEMS-like white noise of 5 mrad/s
per reading) the heading error is a small fraction of that, and /diagnostics reports the
disagreement with the wheels' turn ratio (1.03).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from walkassist_ros.session.graph import GraphResult, run_graph  # noqa: E402

COUNTS = 4096


def _track_off(gyro: bool, record: Path | None = None) -> GraphResult:
    """The turn-around route with the plant's half track 3 % off, 4096 counts, a noisy gyro; gyro fused or not."""
    return run_graph('turn_around', executor='events', timeout=180.0, record=record, mock_overrides=[
        Parameter('plant.half_track_scale', value=1.03), Parameter('sensors.encoder_counts', value=COUNTS),
        Parameter('sensors.gyro_noise', value=0.005)], controller_overrides=[Parameter('odom.gyro', value=gyro)])


def test_odometry_at_topic_level_is_within_2_mm_with_4096_counts() -> None:
    """S-shaped route, 4096-count encoders and the gyro, topic-level mock: the odometry within 2 mm."""
    r = run_graph('s_shape', executor='events', timeout=180.0,
                  mock_overrides=[Parameter('sensors.encoder_counts', value=COUNTS)])
    assert r.goal_reached, r.message
    err = math.hypot(r.odom_error['x'], r.odom_error['y'])
    print(f'topic path, {COUNTS} counts: odometry error {err * 1e3:.3f} mm, heading {r.odom_error["theta"]:.2e} rad')
    assert err <= 2e-3 and abs(r.odom_error['theta']) <= 1e-3


def test_a_gyro_cuts_the_heading_error_of_a_wrong_track_to_a_quarter(tmp_path: Path) -> None:
    """Half track 3 % off: the heading error at the goal with the gyro is at most a quarter of the wheels' alone."""
    from walkassist_ros.bag import Reader

    wheels = _track_off(gyro=False)
    fused = _track_off(gyro=True, record=tmp_path / 'session')
    assert wheels.goal_reached and fused.goal_reached
    head_w, head_g = abs(wheels.odom_error['theta']), abs(fused.odom_error['theta'])
    pos_w = math.hypot(wheels.odom_error['x'], wheels.odom_error['y'])
    pos_g = math.hypot(fused.odom_error['x'], fused.odom_error['y'])
    goal_w = math.hypot(wheels.final_error['x'], wheels.final_error['y'])
    goal_g = math.hypot(fused.final_error['x'], fused.final_error['y'])
    print(f'half track 3 % off: odometry heading error {head_w:.4f} rad (wheels) vs {head_g:.4f} rad (gyro), '
          f'position {pos_w:.3f} vs {pos_g:.3f} m; true goal distance {goal_w:.3f} vs {goal_g:.3f} m, '
          f'true goal heading {abs(wheels.final_error["theta"]):.4f} vs {abs(fused.final_error["theta"]):.4f} rad')
    assert head_w == pytest.approx(0.03 * 3 * math.pi / 2, rel=0.15)  # the wheels over-read 3 pi / 2 of turning
    assert head_g <= 0.25 * head_w
    assert abs(fused.final_error['theta']) <= 0.25 * abs(wheels.final_error['theta'])
    assert goal_g <= 0.25 * goal_w
    # the node said so while it turned: WARN with the wheels' turn ratio, the gyro in use
    assert fused.bag is not None
    with Reader(fused.bag) as bag:
        statuses = [st for m in bag.messages(['/diagnostics']) for st in bag.deserialize(m).status
                    if st.name == 'mpc_controller: odometry']
    warned = [{kv.key: kv.value for kv in st.values} for st in statuses if st.level == b'\x01']
    assert warned, 'no odometry WARN on /diagnostics'
    ratios = [float(w['turn_ratio']) for w in warned if w['turn_ratio'] != 'nan']
    assert ratios and all(w['gyro'] == 'True' for w in warned)
    assert sum(ratios) / len(ratios) == pytest.approx(1.03, abs=0.01)
    assert 'disagree' in next(st.message for st in statuses if st.level == b'\x01')
