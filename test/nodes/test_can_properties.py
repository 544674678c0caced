"""Property test at the driver: every torque frame on the bus satisfies the governor's invariant.

wheel_drives (source can, a virtual bus) on a hand-set clock, not spun: the test calls its command,
imu and timer callbacks itself and puts crafted feedback frames (cantools, dbc_frames.py) on the
bus, waiting each time until the driver's receive thread is done with them. Hypothesis draws
random and adversarial sequences: commands (NaN, infinite, huge, hold, stale, future and missing
stamps), feedback pairs (random speeds, status bits, one wheel missing, gaps up to 0.3 s), imu
messages (non-finite, stale) and timer ticks. Every frame handed to the bus is decoded with
cantools and checked, in the order things happened, against the invariant of
walkassist_ros/control/safety.py with respect to the latest wheel speeds the driver had accepted
(the wheel_states it published) and the envelope those measurements give:

* |tau| <= torque_limit; a frame with Hold=1 carries zero torque;
* no accepted speed within speed_max_age: zero torque and hold;
* w > w_s: tau <= g_hi; w < -w_s: tau >= g_lo; |w| <= w_s: g_lo <= tau <= g_hi (passive: g = 0).

The envelope [g_lo, g_hi] is that of a reference SafetyGovernor fed the same accepted
measurements; everything else is checked from the frames and the accepted speeds alone.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mock_rig import ros  # type: ignore[import-not-found]
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu, JointState

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'can'))
from can_rig import FakeClock, wait_for  # noqa: E402
from dbc_frames import Frames  # noqa: E402

from walkassist_ros.control.params import Mode  # noqa: E402
from walkassist_ros.control.safety import GovernorParams, SafetyGovernor  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.checks import to_time_msg  # noqa: E402
from walkassist_ros.nodes.wheel_drives import WheelDrives  # noqa: E402
from walkassist_ros.session.can_graph import can_bus_parameters  # noqa: E402

_seq = itertools.count()
LIMIT = 10.0
SPEED_MAX_AGE = 0.05
STANDSTILL = 0.01
TOL = 1e-9


@dataclass
class Rig:
    """One driver (one mode), its bus, the event log the spies write, the reference governor."""

    driver: WheelDrives
    bus: can.BusABC
    clock: FakeClock
    mode: Mode
    frames: Frames = field(default_factory=Frames)
    log: list[tuple[str, float, Any]] = field(default_factory=list)
    handled: int = 0
    checked: int = 0


def _make(ctx: Any, mode: Mode, clock: FakeClock) -> Rig:
    channel = f'prop-{mode.value}-{os.getpid()}-{next(_seq)}'
    driver = WheelDrives(context=ctx, node_name=f'wheel_drives_{mode.value}', clock=clock, parameter_overrides=[
        *can_bus_parameters('virtual', channel), Parameter('mode', value=mode.value)])
    bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    rig = Rig(driver, bus, clock, mode)
    wb = driver.can_drive.link.driver  # type: ignore[union-attr]
    # spies, in the order things happen: accepted wheel speeds (the published wheel_states), accepted slope
    # readings, and every frame handed to the bus
    publish = driver._pub.publish

    def published(msg: JointState) -> None:
        rig.log.append(('speeds', msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, tuple(msg.velocity)))
        publish(msg)
    driver._pub.publish = published  # type: ignore[method-assign]
    update_slope = driver.governor.update_slope

    def slope(t: float, fx: float) -> bool:
        ok = update_slope(t, fx)
        if ok:
            rig.log.append(('slope', t, fx))
        return ok
    driver.governor.update_slope = slope  # type: ignore[method-assign]
    send = wb.bus.send

    def sent(msg: can.Message, timeout: float | None = None) -> None:
        send(msg, timeout)
        rig.log.append(('frame', clock.t, msg))
    wb.bus.send = sent  # type: ignore[method-assign]
    inner = wb.on_update

    def counted(device: str, reading: Any) -> None:
        try:
            inner(device, reading)
        finally:
            rig.handled += 1
    wb.on_update = counted
    return rig


# -------------------------------------------------------------------------------------- actions

finite_torque = st.floats(-30.0, 30.0, allow_nan=False)
any_torque = st.one_of(finite_torque, finite_torque, st.sampled_from([math.nan, math.inf, -math.inf, 1e6, -1e6,
                                                                      1e300, 10.0, -10.0, 0.0]))
stamp_kind = st.sampled_from(['fresh', 'fresh', 'fresh', 'stale', 'future', 'zero'])
speed = st.one_of(st.floats(-25.0, 25.0, allow_nan=False), st.sampled_from([0.0, 0.005, -0.005, 0.011, -0.011]))
bits = st.sampled_from([{}, {}, {}, {}, {'Enabled': 0}, {'BrakeEngaged': 1}, {'WatchdogTripped': 1},
                        {'TorqueLimited': 1}, {'FaultEncoder': 1}])
short = st.sampled_from([0.001, 0.005, 0.01, 0.01, 0.01])
dt = st.one_of(short, short, short, short, st.floats(0.001, 0.3))

feedback = st.tuples(st.just('feedback'), dt, speed, speed, bits, bits, st.booleans(), st.integers(0, 9))
command = st.tuples(st.just('command'), dt, any_torque, any_torque, st.booleans(), stamp_kind)
imu = st.tuples(st.just('imu'), dt, st.one_of(st.floats(-15.0, 15.0, allow_nan=False),
                                              st.sampled_from([math.nan, math.inf, 9.81])), stamp_kind)
tick = st.tuples(st.just('tick'), dt)
actions = st.lists(st.one_of(feedback, feedback, feedback, command, command, imu, tick), min_size=5, max_size=40)


def _stamp(kind: str, now: float, draw: float) -> Any:
    if kind == 'zero':
        return to_time_msg(0.0)
    offset = {'fresh': -0.02 * draw, 'stale': -(0.06 + draw), 'future': 0.05 + draw}[kind]
    return to_time_msg(max(0.0, now + offset))


def _act(rig: Rig, action: tuple[Any, ...]) -> None:
    kind, step = action[0], action[1]
    rig.clock.advance(step)
    d = rig.driver
    if kind == 'feedback':
        _, _, w_r, w_l, b_r, b_l, both, hb = action
        msgs = []
        if hb < 8:  # mostly the heartbeats too (their silence is a fault of its own)
            msgs += [rig.frames.heartbeat('right'), rig.frames.heartbeat('left')]
        msgs.append(rig.frames.feedback('right', w_r, dt=step, **b_r))
        if both:
            msgs.append(rig.frames.feedback('left', w_l, dt=step, **b_l))
        n = rig.handled + (2 if both else 1)
        for m in msgs:
            rig.bus.send(m)
        assert wait_for(lambda: rig.handled >= n, timeout=10.0), 'the driver did not handle the feedback'
    elif kind == 'command':
        _, _, tau_r, tau_l, hold, sk = action
        msg = JointState(name=list(topics.WHEEL_NAMES), effort=[float(tau_r), float(tau_l)],
                         position=[0.0, 0.0] if hold else [])
        msg.header.stamp = _stamp(sk, rig.clock.t, abs(math.sin(step * 977.0)))
        d._on_command(msg)
    elif kind == 'imu':
        _, _, fx, sk = action
        msg = Imu()
        msg.header.stamp = _stamp(sk, rig.clock.t, abs(math.sin(step * 577.0)))
        msg.linear_acceleration.x, msg.linear_acceleration.z = float(fx), 9.81
        d._on_imu(msg)
    d._on_cycle()
    d._on_timer()


#: Slack [s] between the driver's clock and a frame's log time at the speed-age bound.
CLOCK_SLACK = 1e-3


def _check(rig: Rig, oracle: SafetyGovernor, start: int) -> None:
    """Replay the log from ``start``: measurements feed the reference, frames are checked against it."""
    latest: tuple[float, float, float] | None = None
    pending: dict[str, Any] = {}
    for kind, t, item in rig.log[start:]:
        if kind == 'speeds':
            assert len(item) == 2 and all(math.isfinite(v) for v in item)
            oracle.update_speeds(t, item[0], item[1])
            latest = (t, item[0], item[1])
        elif kind == 'slope':
            assert math.isfinite(item) and math.isfinite(t)
            oracle.update_slope(t, item)
        else:
            f = rig.frames.decode_command(item)
            assert f is not None, item
            pending[f.wheel] = f
            if f.wheel != 'left':
                continue
            r, l = pending.pop('right'), pending.pop('left')  # noqa: E741
            rig.checked += 1
            for frame in (r, l):
                assert abs(frame.torque) <= LIMIT + TOL, (t, frame)
                assert not frame.hold or frame.torque == 0.0, ('hold with torque', t, frame)
            age = math.inf if latest is None else t - latest[0]
            unknown = r.torque == 0.0 and l.torque == 0.0 and r.hold and l.hold
            if age > SPEED_MAX_AGE + CLOCK_SLACK:
                assert unknown, ('unknown speed', t, latest, r, l)
                continue
            if unknown and age > SPEED_MAX_AGE - CLOCK_SLACK:
                continue  # at the bound: the driver's clock and the frame's log time differ by microseconds
            env = oracle.envelope(t)
            if rig.mode is Mode.PASSIVE:
                assert (env.lo, env.hi) == (0.0, 0.0)
            for frame, w in ((r, latest[1]), (l, latest[2])):
                if w > STANDSTILL:
                    assert frame.torque <= env.hi + TOL, ('drives forward', t, w, env, frame)
                elif w < -STANDSTILL:
                    assert frame.torque >= env.lo - TOL, ('drives backward', t, w, env, frame)
                else:
                    assert env.stand_lo - TOL <= frame.torque <= env.stand_hi + TOL, ('standing', t, w, env, frame)
    assert not pending, pending


def test_every_torque_frame_satisfies_the_invariant() -> None:
    """300 random and adversarial sequences in active and passive mode: no frame breaks the invariant."""
    with ros() as (ctx, _ex, nodes):
        clock = FakeClock(1000.0)
        rigs = {m: _make(ctx, m, clock) for m in (Mode.ACTIVE, Mode.PASSIVE)}
        nodes += [r.driver for r in rigs.values()]

        @settings(max_examples=300, deadline=timedelta(seconds=20), derandomize=True, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
        @given(mode=st.sampled_from([Mode.ACTIVE, Mode.PASSIVE]), w0=speed, fx0=st.floats(-3.0, 3.0),
               tau0=finite_torque, seq=actions)
        def run(mode: Mode, w0: float, fx0: float, tau0: float, seq: list[tuple[Any, ...]]) -> None:
            rig = rigs[mode]
            # a fresh start: everything before is stale (and older than the CAN layer's longest back-off, 5 s)
            clock.advance(6.0)
            rig.driver._on_cycle()
            rig.driver.governor.reset()
            oracle = SafetyGovernor(GovernorParams(mode=mode, torque_limit=LIMIT))
            start = len(rig.log)
            # warm-up: healthy drives at w0 until the driver publishes their feedback again (their conditions
            # clear after the back-off, up to 5 s when the last example made them recur), a slope reading and a
            # fresh command, so that the sequence starts from a walker in use
            c = rig.driver.counts
            for _ in range(150):  # 40 ms apart: inside every timeout, 6 s at most
                n = c['published']
                _act(rig, ('feedback', 0.04, w0, w0, {}, {}, True, 0))
                if c['published'] > n and rig.driver.can_drive.link.driver.healthy():  # type: ignore[union-attr]
                    break
            _act(rig, ('imu', 0.0, fx0, 'fresh'))
            _act(rig, ('command', 0.0, tau0, tau0, False, 'fresh'))
            for action in seq:
                _act(rig, action)
            _check(rig, oracle, start)

        try:
            run()
        finally:
            for r in rigs.values():
                r.bus.shutdown()
        # the sequences did reach the interesting states
        for r in rigs.values():
            c = r.driver.governor.counts
            n = r.driver.counts
            assert r.checked > 1000 and c['clipped'] > 20 and c['dissipative'] > 20 and n['non_finite_commands'] > 10 \
                and n['repeats'] > 100, (r.mode, r.checked, c, n)
        assert rigs[Mode.ACTIVE].driver.counts['commands'] > 200
