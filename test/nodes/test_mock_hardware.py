"""The mock hardware node: rate and sim time, lock-step determinism, drive model, parameters.

Launch-free: a private Context per test, the nodes on one executor, shut down in ``finally``.
Loops spin until a condition holds, bounded by a generous wall-clock deadline; no timing assertions.
"""

from __future__ import annotations

import itertools
import math
import statistics
from pathlib import Path
from typing import Any

import pytest
from mock_rig import DT, Answerer, Probe, mock, ros, spin_until  # type: ignore[import-not-found]
from nav_msgs.msg import Odometry
from process_rig import ProcessGraph  # type: ignore[import-not-found]
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.safety import GovernorParams, SafetyGovernor
from walkassist_ros.control.terrain import terrain_from_config
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import quaternion_yaw, to_sec
from walkassist_ros.sim.user import UserForce
from walkassist_ros.sim.walker import SimulatedWalker


def test_publishes_at_its_rate_on_sim_time_and_the_clock_advances() -> None:
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, lock_step=False)
        probe = Probe(ctx, sim_time=True)
        nodes += [m, probe]
        ex.add_node(m)
        ex.add_node(probe)
        assert spin_until(ex, lambda: len(probe.wheel) >= 60 and len(probe.force) >= 60 and len(probe.imu) >= 60)
        stamps = [to_sec(w.header.stamp) for w in probe.wheel]
        steps = [b - a for a, b in itertools.pairwise(stamps)]
        # consecutive samples one tick (1/rate of sim time) apart, on multiples of 1/rate
        assert all(abs(s - DT) < 1e-8 for s in steps), steps
        assert all(abs(t / DT - round(t / DT)) < 1e-6 for t in stamps)
        assert stamps[0] >= 1.0  # start_time: never a zero stamp
        assert spin_until(ex, lambda: probe.clock[-1] >= stamps[-1] - 1e-9)  # /clock keeps up with the samples
        assert probe.clock == sorted(probe.clock)
        assert probe.get_clock().now().nanoseconds * 1e-9 > 1.0  # the probe runs on the mock's clock
        w = probe.wheel[-1]
        assert list(w.name) == list(topics.WHEEL_NAMES) and len(w.position) == len(w.velocity) == len(w.effort) == 2
        f = probe.force[-1]
        assert f.header.frame_id == topics.FRAME_BASE
        walk_t = to_sec(f.header.stamp) - 1.0
        assert f.wrench.force.x == pytest.approx(UserForce()(walk_t))  # no noise by default
        imu = probe.imu[-1]
        assert imu.orientation_covariance[0] == -1.0
        # standing (the watchdog holds it: nobody commands): the accelerometer reads g cos(alpha) up
        assert imu.linear_acceleration.z == pytest.approx(9.81, rel=1e-3)
        assert m.true_state().locked
        assert any(name == 'mock_hardware: command' and level == 2 for name, level, _ in probe.diag)


def _law(t: float, msg: JointState) -> tuple[float, float, bool]:
    """Brake lightly with a turn: deterministic in the wheel state only."""
    w_r, w_l = msg.velocity
    return -0.05 * w_r + 0.02, -0.05 * w_l - 0.02, False


def _lock_step_run(walk_time: float = 1.0) -> tuple[list[tuple[float, ...]], list[tuple[float, ...]], Any]:
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, history=True, sensors__force_noise=0.2, sensors__accel_noise=0.05, sensors__encoder_counts=4096)
        ans = Answerer(ctx, _law)
        nodes += [m, ans]
        ex.add_node(m)
        ex.add_node(ans)
        n = round(walk_time / DT)
        assert spin_until(ex, lambda: m.walker.ticks >= n)
        seen = [(to_sec(w.header.stamp), *w.position, *w.velocity, *w.effort) for w in ans.received[:n]]
        assert m.counts['lock_step_timeouts'] == 0
        assert m.counts['refused_commands'] == 0
        return seen, list(m.history[:n]), m.true_state()  # type: ignore[index]


def test_lock_step_runs_are_deterministic_and_equal_the_plain_simulation() -> None:
    a_seen, a_hist, a_state = _lock_step_run()
    b_seen, b_hist, b_state = _lock_step_run()
    assert a_seen == b_seen
    assert a_hist == b_hist
    assert a_state == b_state
    assert a_state.y > 0.01 and a_state.user_work > 0.0  # the user pushed it forward
    # the same loop without ROS: the node is a shell around SimulatedWalker and its governor
    config = Config()
    governor = SafetyGovernor(GovernorParams(torque_limit=config.guidance.torque_limit))
    walker = SimulatedWalker(config, terrain_from_config(config.terrain), Pose2D(0.0, 0.0, math.pi / 2),
                             UserForce(), force_noise=0.2, accel_noise=0.05, encoder_counts=4096, history=True,
                             governor=governor)
    plain = []
    for _ in range(len(a_seen)):
        wheel = next(s for topic, s in walker.samples() if topic == topics.WHEEL_STATES)
        plain.append((wheel.stamp, *wheel.position, *wheel.velocity, *wheel.effort))
        msg = JointState(velocity=list(wheel.velocity))
        walker.command(*_law(wheel.stamp, msg))
        walker.advance()
    assert len(plain) == len(a_seen)
    for mine, theirs in zip(plain, a_seen):
        assert mine == pytest.approx(theirs, abs=1e-9)


def test_energy_bookkeeping_of_the_true_state() -> None:
    _, hist, state = _lock_step_run(1.5)
    rows = hist
    f_v = [(r[0], r[9] * r[5]) for r in rows]
    work = sum(0.5 * (a[1] + b[1]) * (b[0] - a[0]) for a, b in itertools.pairwise(f_v))
    assert state.user_work == pytest.approx(work, rel=0.02)
    config = Config()
    m_g = config.robot.mass * config.robot.gravity
    assert state.gravity_work == pytest.approx(m_g * (state.z - rows[0][3]), rel=1e-6, abs=1e-9)


def test_hold_request_locks_at_standstill_and_a_torque_command_releases() -> None:
    phase = {'hold': True}

    def law(t: float, msg: JointState) -> tuple[float, float, bool]:
        return 0.0, 0.0, phase['hold']

    with ros() as (ctx, ex, nodes):
        m = mock(ctx)
        ans = Answerer(ctx, law)
        nodes += [m, ans]
        ex.add_node(m)
        ex.add_node(ans)
        assert spin_until(ex, lambda: m.walker.ticks >= 100)
        s = m.true_state()
        assert s.locked and s.y == 0.0 and s.v == 0.0  # the user pushes 10 N, the brake holds
        phase['hold'] = False
        assert spin_until(ex, lambda: m.walker.ticks >= 200)
        s = m.true_state()
        assert not s.locked and s.y > 0.005 and s.v > 0.0


def test_hold_request_locks_when_the_speed_changes_sign_on_a_slope() -> None:
    """Walking uphill, the user lets go; braking with hold asked for, the walker stops and never rolls back.

    The braking torque is a constant -2 N m (it would drive the walker backwards once it stands);
    the speed falls by more than the standstill speed per tick, so the lock must come at the sign change.
    """
    state = {'hold': False}

    def law(t: float, msg: JointState) -> tuple[float, float, bool]:
        return (-2.0, -2.0, True) if state['hold'] else (0.0, 0.0, False)

    with ros() as (ctx, ex, nodes):
        m = mock(ctx, start__y=2.5, user__mean=60.0, user__ripple=0.0, user__release_after=0.5, history=True)
        ans = Answerer(ctx, law)
        nodes += [m, ans]
        ex.add_node(m)
        ex.add_node(ans)
        assert spin_until(ex, lambda: m.walker.t >= 0.5)
        assert m.true_state().v > 0.05  # pushed uphill
        state['hold'] = True
        assert spin_until(ex, lambda: m.true_state().locked)
        y_stop = m.true_state().y
        assert spin_until(ex, lambda: m.walker.t >= 2.0)
        s = m.true_state()
        assert s.locked and s.y == y_stop and s.v == 0.0
        ys = [row[2] for row in m.history]
        assert all(b >= a for a, b in itertools.pairwise(ys))  # not even a millimetre back downhill


def test_drive_watchdog_brakes_and_holds_a_walker_rolling_downhill() -> None:
    """Commands stop while the walker rolls back on the slope: it brakes, locks and stays."""
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, start__y=3.0, user__mean=0.0, lock_step_timeout=0.002)
        ans = Answerer(ctx, lambda t, msg: (0.0, 0.0, False) if t < 1.5 else None)
        probe = Probe(ctx)
        nodes += [m, ans, probe]
        for node in nodes:
            ex.add_node(node)
        assert spin_until(ex, lambda: m.walker.t >= 0.5)
        s = m.true_state()
        assert s.v < -0.05 and not s.locked  # rolling back downhill, no brake
        assert spin_until(ex, lambda: m.walker.t >= 2.5)
        s = m.true_state()
        assert s.locked and s.v == 0.0
        y_held = s.y
        assert spin_until(ex, lambda: m.walker.t >= 3.0)
        assert m.true_state().y == y_held
        assert spin_until(ex, lambda: any(n == 'mock_hardware: command' and lvl == 2 and 'holding brake' in text
                                          for n, lvl, text in probe.diag))


def test_invalid_commands_are_refused_and_do_not_move_the_walker() -> None:
    def law(t: float, msg: JointState) -> tuple[float, float, bool]:
        return math.nan, 1.0, False

    with ros() as (ctx, ex, nodes):
        m = mock(ctx, user__mean=0.0)
        ans = Answerer(ctx, law)
        nodes += [m, ans]
        ex.add_node(m)
        ex.add_node(ans)
        assert spin_until(ex, lambda: m.walker.ticks >= 50)
        assert m.counts['refused_commands'] >= 49 and m.counts['commands'] == 0
        assert m.true_state().locked and m.true_state().v == 0.0


def test_bad_parameters_are_refused_with_a_reason_and_the_old_value_stays() -> None:
    with ros() as (ctx, _, nodes):
        with pytest.raises(ParameterError, match='rate'):
            mock(ctx, rate=100.0)
        with pytest.raises(ParameterError, match='robot.mass'):
            mock(ctx, robot__mass=-1.0)
        m = mock(ctx, lock_step=False)
        nodes.append(m)
        bad: list[SetParametersResult] = m.set_parameters([Parameter('user.period', value=-1.0)])
        assert not bad[0].successful and 'user.period' in bad[0].reason
        assert m.get_parameter('user.period').value == 4.0
        bad = m.set_parameters([Parameter('faults.dropout.topic', value='odom')])
        assert not bad[0].successful and 'faults.dropout.topic' in bad[0].reason
        bad = m.set_parameters([Parameter('rate', value=400.0)])
        assert not bad[0].successful
        ok = m.set_parameters([Parameter('user.mean', value=5.0)])
        assert ok[0].successful and m.walker.user.mean == 5.0
        ok = m.set_parameters([Parameter('faults.nan.topic', value='imu'), Parameter('faults.nan.duration', value=1.0)])
        assert all(r.successful for r in ok) and m.walker.faults[topics.IMU].nan.corrupts(0.5)


def test_autostart_false_publishes_nothing_until_start() -> None:
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, autostart=False, lock_step=False)
        probe = Probe(ctx)
        nodes += [m, probe]
        ex.add_node(m)
        ex.add_node(probe)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        assert m.walker.ticks == 0 and not probe.wheel and not probe.clock
        m.start()
        assert spin_until(ex, lambda: len(probe.wheel) >= 5 and len(probe.clock) >= 5)
        # or through the parameter (a separate process: its set_parameters service)
        late = mock(ctx, autostart=False, lock_step=False, use_sim_clock=False)
        nodes.append(late)
        ex.add_node(late)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        assert late.walker.ticks == 0
        assert late.set_parameters([Parameter('autostart', value=True)])[0].successful
        assert spin_until(ex, lambda: late.walker.ticks >= 5)


def test_without_the_sim_clock_it_runs_at_wall_pace_on_the_node_clock() -> None:
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, use_sim_clock=False)
        probe = Probe(ctx)
        nodes += [m, probe]
        ex.add_node(m)
        ex.add_node(probe)
        assert spin_until(ex, lambda: len(probe.wheel) >= 10)
        assert not probe.clock  # no /clock: the graph runs on wall time
        now = probe.get_clock().now().nanoseconds * 1e-9
        stamps = [to_sec(w.header.stamp) for w in probe.wheel]
        assert all(0.0 <= now - t < 60.0 for t in stamps)  # node-clock stamps, not sim time from 1 s
        assert all(b > a for a, b in itertools.pairwise(stamps))  # the clock's now at each tick
        assert m.walker.stamp == pytest.approx(m.walker.start_time + m.walker.t, abs=1e-6)


def test_ground_truth_is_the_true_state_every_fifth_tick() -> None:
    """Parameter ground_truth: nav_msgs/Odometry of the true pose and speeds, frame odom -> base_link."""
    with ros() as (ctx, ex, nodes):
        off = mock(ctx, lock_step=False)
        nodes.append(off)
        assert off.count_publishers(topics.GROUND_TRUTH) == 0  # off by default
        off.destroy_node()
        nodes.remove(off)
        m = mock(ctx, ground_truth=True, history=True)
        ans = Answerer(ctx, lambda t, msg: (0.0, 0.0, False))
        truth: list[Odometry] = []
        ans.create_subscription(Odometry, topics.GROUND_TRUTH, truth.append, topics.CONTROL_QOS)
        nodes += [m, ans]
        ex.add_node(m)
        ex.add_node(ans)
        assert spin_until(ex, lambda: len(truth) >= 40)
        rows = {round(r[0], 9): r for r in m.history}  # type: ignore[union-attr]
        stamps = [to_sec(o.header.stamp) for o in truth]
        assert all(abs((b - a) - 5 * DT) < 1e-9 for a, b in itertools.pairwise(stamps))
        for o in truth:
            assert o.header.frame_id == topics.FRAME_ODOM and o.child_frame_id == topics.FRAME_BASE
            r = rows[round(to_sec(o.header.stamp), 9)]
            p, q, tw = o.pose.pose.position, o.pose.pose.orientation, o.twist.twist
            assert (p.x, p.y, p.z, tw.linear.x, tw.angular.z) == pytest.approx((r[1], r[2], r[3], r[5], r[6]))
            assert quaternion_yaw(q.x, q.y, q.z, q.w) == pytest.approx(r[4])
        assert truth[-1].pose.pose.position.y > 0.01  # the walker walked, and the truth says so


def test_lock_step_timeouts_are_reported_and_recovered_from() -> None:
    """The controller stops answering for a while: the mock goes on after the timeout, then lock-steps again."""
    answering = {'on': True}
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, lock_step_timeout=0.02)
        ans = Answerer(ctx, lambda t, msg: (0.0, 0.0, False) if answering['on'] else None)
        probe = Probe(ctx)
        nodes += [m, ans, probe]
        for node in nodes:
            ex.add_node(node)
        assert spin_until(ex, lambda: m.walker.ticks >= 20)
        answering['on'] = False
        assert spin_until(ex, lambda: m.counts['lock_step_timeouts'] >= 10)
        answering['on'] = True
        ticks = m.walker.ticks
        timeouts = m.counts['lock_step_timeouts']
        assert spin_until(ex, lambda: m.walker.ticks >= ticks + 50)
        assert m.counts['lock_step_timeouts'] <= timeouts + 1
        lock = [(lvl, text) for n, lvl, text in probe.diag if n == 'mock_hardware: lock_step']
        assert lock and lock[0][0] == 1 and lock[-1][0] == 0  # WARN, then OK again


# -- the safety governor at the mock (interface topics) ------------------------------------------------

def _governed_run(law: Any, walk_time: float = 2.0, **params: Any) -> tuple[list[tuple[float, ...]], Any, Any,
                                                                            dict[float, float]]:
    """Lock-step run with a scripted controller.

    Returns the history, the governor's counts, the final true state and the upper end [N m] of the
    governor's compensation envelope by stamp [s] (read when the wheel state of that stamp arrives,
    i.e. the envelope the tick from that stamp is governed with).
    """
    envelope: dict[float, float] = {}
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, history=True, **params)
        assert m.governor is not None
        gov = m.governor

        def answer(t: float, msg: JointState) -> tuple[float, float, bool] | None:
            envelope[round(t, 9)] = gov.envelope(t).hi
            return law(t, msg)

        ans = Answerer(ctx, answer)
        nodes += [m, ans]
        ex.add_node(m)
        ex.add_node(ans)
        assert spin_until(ex, lambda: m.walker.ticks >= round(walk_time / DT))
        return list(m.history), gov.counts, m.true_state(), envelope  # type: ignore[arg-type]


def test_rogue_forward_torque_on_flat_ground_is_clipped_to_the_envelope() -> None:
    """+10 N m on both wheels of a walker pushed forward on flat ground reaches the plant only within the envelope."""
    flat = {'terrain__kind': 'flat'}
    rogue_rows, counts, rogue, hi = _governed_run(lambda t, msg: (10.0, 10.0, False), **flat)
    _, free_counts, free, _ = _governed_run(lambda t, msg: (0.0, 0.0, False), **flat)
    assert counts['clipped'] > 0 and counts['dissipative'] > 0
    assert free_counts['clipped'] == 0
    assert free.v > 0.3  # the user's push alone
    robot = Config().robot
    extra = 0.0  # the speed the envelope's torques can add to the push, integral 2 hi / (m r) dt [m/s]
    for prev, row in itertools.pairwise(rogue_rows):
        allowed = hi[round(prev[0], 9)]  # the tick from prev[0] to row[0] is governed at prev[0]
        assert max(row[7], row[8]) <= allowed + 1e-12, (row[0], row[7], row[8], allowed)
        extra += 2.0 * allowed / (robot.mass * robot.wheel_radius) * (row[0] - prev[0])
    # at most a tenth of the +10 N m asked (0.66 N m at the start: the first imu sample of a walker
    # that is not yet locked reads the push as a slope; 0.18 N m, the slope margin, after 0.3 s)
    assert max(hi.values()) < 1.0
    assert free.v < rogue.v <= free.v + extra + 1e-9  # beyond the push: only what the envelope gives


def test_passive_mode_forward_torque_at_forward_speed_never_reaches_the_plant() -> None:
    """Passive mode: +5 N m while the user pushes forward is clipped to zero; the walk equals a zero-torque one."""
    rogue_rows, counts, _, _ = _governed_run(lambda t, msg: (5.0, 5.0, False), 1.5, mode='passive')
    free_rows, _, _, _ = _governed_run(lambda t, msg: (0.0, 0.0, False), 1.5, mode='passive')
    assert counts['dissipative'] > 0
    assert all(r[7] <= 0.0 and r[8] <= 0.0 for r in rogue_rows)
    assert rogue_rows == free_rows
    assert rogue_rows[-1][5] > 0.1  # the walker did walk forward


def test_a_held_brake_torque_is_regoverned_when_the_speed_changes_sign() -> None:
    """One -3 N m command, held: once the walker stops it would drive it backwards; re-governed, it cannot."""
    config = Config().replace(terrain={'kind': 'flat'})

    def run(governor: SafetyGovernor | None) -> tuple[list[tuple[float, ...]], list[tuple[float, float]]]:
        walker = SimulatedWalker(config, terrain_from_config(config.terrain), Pose2D(0.0, 0.0, math.pi / 2),
                                 UserForce(30.0, 0.0, 4.0, release_after=0.5), command_timeout=10.0,
                                 history=True, governor=governor)
        allowed = []  # (measured speed of the left wheel [rad/s], lowest torque allowed [N m]) per tick
        for k in range(round(1.5 / DT)):
            wheel = next(s for topic, s in walker.samples() if topic == topics.WHEEL_STATES)
            if k == 0:
                walker.command(0.0, 0.0, False)
            elif k == round(0.5 / DT):
                walker.command(-3.0, -3.0, False)  # brake, then no further command: the drives hold it
            if governor is not None:
                allowed.append((wheel.velocity[1], governor.envelope(walker.stamp).lo))
            walker.advance()
        assert walker.history is not None
        return walker.history, allowed

    ungoverned, _ = run(None)
    assert min(r[5] for r in ungoverned) < -0.5  # the held brake torque drives the walker backwards
    gov = SafetyGovernor(GovernorParams(torque_limit=config.guidance.torque_limit))
    rows, allowed = run(gov)
    assert gov.counts['dissipative'] > 0
    # row k + 1 holds the torque of the tick from row k, governed with the speed measured then
    backwards = [(w, lo, row) for (w, lo), row in zip(allowed, rows[1:]) if w < -gov.params.standstill_speed]
    assert backwards and all(min(row[7], row[8]) >= lo - 1e-12 for _, lo, row in backwards)
    assert all(row[7] > -3.0 for _, _, row in backwards)  # the held -3 N m no longer acts
    print(f'held -3 N m: slowest {min(r[5] for r in rows):.4f} m/s governed, '
          f'{min(r[5] for r in ungoverned):.4f} m/s ungoverned')
    assert min(r[5] for r in rows) > 0.5 * min(r[5] for r in ungoverned)


def test_a_rogue_torque_does_not_start_a_standing_walker_nobody_pushes() -> None:
    """+10 N m on a walker standing on flat ground with the handles released: it must not move."""
    _, counts, state, _ = _governed_run(lambda t, msg: (10.0, 10.0, False), 2.0, terrain__kind='flat',
                                        user__mean=0.0)
    assert counts['clipped'] > 0
    assert abs(state.y) < 0.01, f'the walker moved {state.y:.3f} m, at {state.v:.3f} m/s'


def test_wall_clock_stamps_follow_the_receiving_clock_in_another_process(tmp_path: Path) -> None:
    """The mock in its own process without the sim clock: stamps within milliseconds of the receiver's clock, ~10 s."""
    with ProcessGraph(tmp_path, nodes=('mpc_controller', 'mock_hardware'), sim_time=False) as g:
        rx = g.subscribe(topics.WHEEL_STATES, JointState)
        g.wait_for(lambda: len(rx) > 10, timeout=30.0, what='wheel states')
        g.spin(10.0)
        offsets = [t - to_sec(m.header.stamp) for t, m in rx]
        stamps = [to_sec(m.header.stamp) for _, m in rx]
        span = stamps[-1] - stamps[0]
        seconds = [[o for o, s in zip(offsets, stamps) if k <= s - stamps[0] < k + 1] for k in range(int(span))]
        medians = [statistics.median(w) for w in seconds if w]
        ordered = sorted(offsets)
        print(f'wall clock: {len(rx)} wheel states over {span:.2f} s; offset receiver clock - stamp: median '
              f'{statistics.median(offsets) * 1e3:.2f} ms, p99 {ordered[int(0.99 * len(ordered))] * 1e3:.2f} ms, '
              f'max {ordered[-1] * 1e3:.2f} ms (sample {offsets.index(ordered[-1])}), min {ordered[0] * 1e3:.2f} ms; '
              f'per-second medians '
              f'{", ".join(f"{m * 1e3:.1f}" for m in medians)} ms')
        assert span > 8.0
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        assert ordered[0] > -0.02  # never stamped ahead of the receiver's clock
        assert max(medians) < 0.02  # no lag that accumulates
        assert ordered[int(0.95 * len(ordered))] < 0.02
        status = g.diag('mpc_controller: wheel_states')
        assert status is not None and status[0] == 0, status  # the controller's input is fresh
