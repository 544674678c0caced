"""The safety envelope with the nodes as separate processes, as on the robot PC (test/nodes/process_rig.py).

mock_hardware (the drives, sensors and their governor; /clock, lock-step), planner and
mpc_controller each run as ``python -m walkassist_ros.nodes.<node>``; this process watches
(guidance_status, /diagnostics, ground_truth) and plays the hostile part. Waits are bounded by
generous wall-clock deadlines; no assertion is on speed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, WrenchStamped
from process_rig import ProcessGraph  # type: ignore[import-not-found]
from sensor_msgs.msg import JointState

from walkassist_ros.control.params import load_config
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import to_sec, to_time_msg, yaw_quaternion
from walkassist_ros.nodes.wheel_messages import torque_command

GOVERNOR = 'mock_hardware: governor'


def _clipped(g: ProcessGraph) -> int:
    """The mock governor's clip count in its latest status (-1: no status yet)."""
    d = g.diag(GOVERNOR)
    return -1 if d is None else int(d[2]['clipped'])


def test_s_shape_as_separate_processes_reaches_the_goal(tmp_path: Path) -> None:
    """The nominal S-shaped run: goal reached, the walker within 0.05 m of the goal, nothing clipped."""
    with ProcessGraph(tmp_path) as g:
        g.wait_for(lambda: g.goal_reached, timeout=150.0, what='guidance_status goal_reached')
        arrival = g.arrival()
        g.wait_for(lambda: g.truth and g.truth[-1].t >= arrival, timeout=10.0, what='ground truth at the arrival')
        g.wait_for(lambda: _clipped(g) >= 0, timeout=10.0, what="the mock governor's status")
        goal = g.scenario.goal
        at = g.truth_at(arrival)
        error = math.hypot(at.x - goal.x, at.y - goal.y)
        gov = g.diag(GOVERNOR)
        print(f'separate processes: arrival {arrival:.3f} s, final error {error * 1e3:.2f} mm, '
              f'governor {gov[2] if gov else None}')
        assert error <= 0.05, (at, goal)
        assert _clipped(g) == 0
        assert not [d for d in g.diagnostics if d[0] == GOVERNOR and d[1] != 0]


def test_rogue_torque_publisher_across_processes_is_clipped(tmp_path: Path) -> None:
    """A rogue node answers every wheel state with +10 N m on flat ground: clipped, only the push speeds it up."""
    with ProcessGraph(tmp_path, params={'terrain.kind': 'flat'}) as g:
        force = g.subscribe(topics.USER_FORCE, WrenchStamped)
        g.wait_for(lambda: bool(g.truth) and g.truth[-1].v > 0.2, timeout=60.0, what='the walker walking')
        clipped_before = _clipped(g)
        pub = g.publisher(topics.WHEEL_TORQUE_CMD, JointState)

        def rogue(t: float, msg: Any) -> None:
            pub.publish(torque_command(msg.header.stamp, 10.0, 10.0, False))

        answered = g.subscribe(topics.WHEEL_STATES, JointState, rogue)
        g.wait_for(lambda: len(answered) > 0, timeout=10.0, what='the rogue to answer')
        t0 = to_sec(answered[0][1].header.stamp)
        g.wait_for(lambda: g.truth[-1].t > t0 + 3.0, timeout=60.0, what='3 s of walk time under the rogue')
        t1 = t0 + 3.0
        rogue_cmds = [m for m in g.torques if list(m.effort) == [10.0, 10.0]]
        # on flat ground, straight or turning, m v_dot = F + (tau_r + tau_l) / r: the drives gave the rest
        mass = load_config().robot.mass
        f = sorted((to_sec(m.header.stamp), m.wrench.force.x) for _, m in force)
        push = sum(0.5 * (a[1] + b[1]) * (b[0] - a[0]) for a, b in zip(f, f[1:]) if t0 <= a[0] and b[0] <= t1) / mass
        dv = g.truth_at(t1).v - g.truth_at(t0).v
        drives = dv - push
        print(f'rogue across processes: {len(answered)} wheel states answered with +10 N m, {len(rogue_cmds)} '
              f'seen; over 3 s dv {dv:.3f} m/s, push {push:.3f} m/s, drives {drives:+.3f} m/s; v max '
              f'{max(r.v for r in g.truth if r.t >= t0):.3f} m/s')
        assert answered and rogue_cmds
        # beyond the push, at most the envelope: on flat ground its slope margin, m g margin for both
        # wheels, plus the slope estimate's transients (0.005 on the sine); ungoverned: several m/s
        assert drives <= 9.81 * (0.02 + 0.005) * 3.0
        g.wait_for(lambda: _clipped(g) > clipped_before, timeout=20.0, what='the governor to report clipped commands')
        print(f'governor {g.diag(GOVERNOR)}')


def _walking(g: ProcessGraph, y: float = 0.5) -> None:
    g.wait_for(lambda: bool(g.truth) and g.truth[-1].v > 0.2 and g.truth[-1].y > y, timeout=90.0,
               what='the walker walking')


def _reached_on_the_true_pose(g: ProcessGraph) -> float:
    """Wait for goal_reached; the true distance [m] from the goal at the planned arrival."""
    g.wait_for(lambda: g.goal_reached, timeout=150.0, what='guidance_status goal_reached')
    arrival = g.arrival()
    g.wait_for(lambda: g.truth and g.truth[-1].t >= arrival, timeout=10.0, what='ground truth at the arrival')
    at = g.truth_at(arrival)
    return math.hypot(at.x - g.scenario.goal.x, at.y - g.scenario.goal.y)


def test_hostile_inputs_across_processes_are_refused_and_the_walk_goes_on(tmp_path: Path) -> None:
    """A wheel sample 90 ms ahead at -40 rad/s, a goal at 1e300, tf_candidates 1e8: refused; goal reached."""
    with ProcessGraph(tmp_path) as g:
        _walking(g)
        t = g.truth[-1].t
        js = JointState()
        js.header.stamp = to_time_msg(t + 0.09)
        js.name = list(topics.WHEEL_NAMES)
        js.velocity = [-40.0, -40.0]
        js.position = [0.0, 0.0]
        g.publish(topics.WHEEL_STATES, js)
        goal = PoseStamped()
        goal.header.frame_id = 'odom'
        goal.header.stamp = to_time_msg(t)
        goal.pose.position.x, goal.pose.position.y = 1e300, 6.0
        goal.pose.orientation.w = 1.0
        g.publish(topics.GOAL_POSE, goal)
        result = g.set_param('mpc_controller', 'guidance.tf_candidates', 100_000_000)
        assert not result.successful and 'tf_candidates' in result.reason
        g.wait_for(lambda: g.truth[-1].t > t + 1.0, timeout=30.0, what='a second of walk time')
        fastest = max(r.v for r in g.truth if r.t >= t)
        # the planner's ERROR comes on /diagnostics at once and with its 1 Hz heartbeat: wait for it
        g.wait_for(lambda: (d := g.diag('planner: goal')) is not None and d[0] == 2, timeout=10.0,
                   what="the planner's goal ERROR on /diagnostics")
        planner = g.diag('planner: goal')
        error = _reached_on_the_true_pose(g)
        print(f'hostile inputs: fastest {fastest:.3f} m/s after the injection, planner {planner}, '
              f'final error {error * 1e3:.2f} mm')
        assert fastest < 0.45, fastest
        assert planner is not None and planner[0] == 2  # ERROR: the goal refused
        assert all(math.isfinite(tau) for m in g.torques for tau in m.effort)
        assert error <= 0.05
        assert g.alive('mpc_controller') and g.alive('planner')


def test_controller_killed_and_restarted_never_guides_from_a_wrong_pose(tmp_path: Path) -> None:
    """SIGKILL mid-walk, restart: it resumes from its pose file (or waits for initialpose); the goal is true."""
    with ProcessGraph(tmp_path) as g:
        _walking(g, y=1.0)
        g.kill('mpc_controller')
        g.spin(1.0)
        seen = len(g.diagnostics)
        g.start('mpc_controller')
        g.wait_for(lambda: any(d[0] == 'mpc_controller: pose' for d in g.diagnostics[seen:]), timeout=60.0,
                   what="the restarted controller's pose status")
        g.wait_for(lambda: g.diag('mpc_controller: pose')[0] == 0 or 'initialpose' in g.diag(
            'mpc_controller: pose')[1], timeout=30.0, what='a resumed pose or the wait for initialpose')
        level, message, _ = g.diag('mpc_controller: pose')
        if level != 0:  # refused to guide: give it the true pose, as RViz's 2D Pose Estimate would
            truth = g.truth[-1]
            msg = PoseWithCovarianceStamped()
            msg.header.frame_id = 'odom'
            msg.header.stamp = to_time_msg(truth.t)
            msg.pose.pose.position.x, msg.pose.pose.position.y = truth.x, truth.y
            q = msg.pose.pose.orientation
            q.x, q.y, q.z, q.w = yaw_quaternion(truth.theta)
            g.publish(topics.INITIAL_POSE, msg)
        error = _reached_on_the_true_pose(g)
        print(f'controller restart: pose status {message!r}, final error on the true pose {error * 1e3:.2f} mm')
        assert error <= 0.05


if __name__ == '__main__':  # pragma: no cover
    raise SystemExit(pytest.main([__file__, '-q', '-s']))
