"""Odometry through the CAN nodes (issue 16): encoder positions, not dead-reckoned speeds.

Before: mpc_controller integrated the wheel speeds. Through the CAN nodes each drive's speed is
a count difference over the mock's 5 ms tick while the feedback frames come every 10 ms (and
their receive stamps jitter by a tick), so every other window was never seen and each frame's
rounding error added up: measured 3-110 mm of odometry error over the S-shaped route with
4096-count encoders, a random walk of the heading (0.004 rad). Now the pose comes from the
positions (control/odometry.py). Also found on the way: the emulated drive re-rounded an angle
that was already a whole number of counts to one count less in about 7 % of the frames.
"""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from walkassist_ros.can.emulator import WalkerEmulator, encoder_counts  # noqa: E402
from walkassist_ros.can.protocol import DRIVES, Protocol  # noqa: E402
from walkassist_ros.session.can_graph import unique_channel  # noqa: E402

COUNTS = 4096


def test_the_emulated_drive_sends_the_count_of_a_whole_count_angle() -> None:
    """An angle of c counts (an encoder model in front) goes out as c, for every c of a 100 m walk."""
    res = 2 * math.pi / COUNTS
    c = np.arange(-1_100_000, 1_100_000, 7)
    assert all(encoder_counts(float(k) * res, COUNTS) == k for k in c.tolist())
    assert encoder_counts(0.999 * res, COUNTS) == 0 and encoder_counts(-0.001 * res, COUNTS) == -1
    # and on the bus: the feedback frame's Position signal
    channel = unique_channel('test-counts')
    a = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    b = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    try:
        protocol = Protocol.load()
        angle = 199_959 * res  # one that a bare floor reads as 199958
        emu = WalkerEmulator(b, protocol, wheels=lambda: ((angle, 0.0), (angle, 0.0)), force=lambda: 0.0,
                             specific_force=lambda: (0.0, 0.0, 9.81), clock=lambda: 0.0, listen=False)
        sent = emu.tick(0.0)
        lay = protocol.layout
        seen = {}
        for _ in range(sent):
            msg = a.recv(1.0)
            assert msg is not None
            for dev in DRIVES:
                spec = protocol.frame(lay.drive(dev).feedback)
                if msg.arbitration_id == spec.frame_id:
                    seen[dev] = int(protocol.decode(msg).values[lay.drive(dev).position])
        assert seen == dict.fromkeys(DRIVES, 199_959)
    finally:
        a.shutdown()
        b.shutdown()


def test_odometry_through_the_can_nodes_is_within_2_mm_with_4096_counts(tmp_path: Path) -> None:
    """S-shaped route, 4096-count encoders, the real CAN nodes: the odometry within 2 mm, honestly covaried."""
    from walkassist_ros.bag import Reader
    from walkassist_ros.session.graph import run_graph

    r = run_graph('s_shape', executor='events', timeout=180.0, channel=unique_channel('test-odom'), hardware='can',
                  record=tmp_path / 'session',
                  mock_overrides=[Parameter('sensors.encoder_counts', value=COUNTS)])
    assert r.goal_reached, r.message
    err = math.hypot(r.odom_error['x'], r.odom_error['y'])
    print(f'CAN path, {COUNTS} counts: odometry error {err * 1e3:.3f} mm, heading {r.odom_error["theta"]:.2e} rad, '
          f'true goal distance {math.hypot(r.final_error["x"], r.final_error["y"]) * 1e3:.2f} mm')
    assert err <= 2e-3
    assert abs(r.odom_error['theta']) <= 1e-3
    # the recorded odom carries the covariance of the estimate: it grows with the distance walked,
    # the heading variance is the wheels' alone (the CAN slope sensor has no gyro), and the true
    # error at the end lies within it
    assert r.bag is not None
    with Reader(r.bag) as bag:
        odom = [bag.deserialize(m) for m in bag.messages(['/odom'])]
    assert len(odom) > 500
    var_xy = np.array([o.pose.covariance[0] + o.pose.covariance[7] for o in odom])
    var_yaw = np.array([o.pose.covariance[35] for o in odom])
    assert var_xy[-1] > 10 * var_xy[0] and var_yaw[-1] > 10 * var_yaw[0]
    assert np.all(np.diff(var_yaw) >= -1e-15)
    assert var_yaw[-1] == pytest.approx(1e-6 + 0.01 ** 2 * r.path_length, rel=0.1)  # odom.heading_noise^2 * distance
    assert err < 3 * math.sqrt(var_xy[-1])
    last = odom[-1].pose.covariance
    cov3 = np.array([[last[0], last[1], last[5]], [last[6], last[7], last[11]], [last[30], last[31], last[35]]])
    assert np.allclose(cov3, cov3.T) and np.all(np.linalg.eigvalsh(cov3) > 0)
    levels = {name: (lvl, msg) for name, lvl, msg in r.diagnostics}
    assert levels['mpc_controller: odometry'] == (0, 'wheels only (no gyro)')
