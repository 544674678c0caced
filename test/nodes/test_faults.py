"""Fault injection at node level: what the mock hardware emits under each fault, and its recovery.

The mock runs in lock-step with a scripted controller that answers every wheel state with zero
torque (the user's 10 N push moves the walker), so that a run is deterministic. Fault windows are
on walk time; stamps are sim time = start_time (1 s) + walk time.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from mock_rig import DT, Answerer, Probe, mock, ros, spin_until  # type: ignore[import-not-found]

from walkassist_ros.nodes.checks import to_sec

START = 1.0  # start_time: sim time of walk time 0
ERROR_LEVEL = DiagnosticStatus.ERROR[0]
WARN_LEVEL = DiagnosticStatus.WARN[0]
OK_LEVEL = DiagnosticStatus.OK[0]


def run(walk_time: float, **params: Any) -> tuple[Probe, Answerer, Any]:
    """Run the mock with ``params`` for ``walk_time`` s; return the probe, the answerer and the mock's counts."""
    with ros() as (ctx, ex, nodes):
        m = mock(ctx, **params)
        probe = Probe(ctx)
        ans = Answerer(ctx, lambda t, msg: (0.0, 0.0, False), clock_of=lambda: m.sim_time)
        nodes += [m, probe, ans]
        for node in nodes:
            ex.add_node(node)
        n = round(walk_time / DT)
        assert spin_until(ex, lambda: m.walker.ticks >= n)
        last = START + n * DT
        # everything published up to the last tick has arrived (no fault acts at the end of a run)
        streams = (probe.force, probe.imu, probe.wheel, ans.received)
        assert spin_until(ex, lambda: all(s and to_sec(s[-1].header.stamp) >= last - 1e-9 for s in streams))
        return probe, ans, dict(m.counts)


def walk(msg: Any) -> float:
    """Walk time [s] of a message's stamp."""
    return to_sec(msg.header.stamp) - START


def levels(probe: Probe, name: str) -> list[tuple[int, str]]:
    """(level, message) of the status ``name`` in the order it was published."""
    return [(lvl, text) for n, lvl, text in probe.diag if n == name]


def test_dropout_silences_the_stream_in_its_window_only() -> None:
    probe, _, _ = run(0.6, faults__dropout__topic='user_force', faults__dropout__start=0.2,
                      faults__dropout__duration=0.1)
    times = [walk(f) for f in probe.force]
    assert not [t for t in times if 0.2 - 1e-9 <= t < 0.3 - 1e-9]
    assert any(t < 0.2 for t in times) and any(t > 0.3 for t in times)
    expected = [k * DT for k in range(round(0.6 / DT) + 1) if not 0.2 - 1e-9 <= k * DT < 0.3 - 1e-9]
    assert len(times) == len(expected) and all(abs(a - b) < 1e-9 for a, b in zip(times, expected))
    # the other streams go on
    assert any(0.2 <= walk(w) < 0.3 for w in probe.wheel) and any(0.2 <= walk(i) < 0.3 for i in probe.imu)
    faults = levels(probe, 'mock_hardware: faults')
    assert (WARN_LEVEL, 'active: dropout(user_force)') in faults
    assert faults[-1] == (OK_LEVEL, 'none active')


def test_nan_values_in_the_window_and_finite_outside() -> None:
    probe, _, _ = run(0.5, faults__nan__topic='imu', faults__nan__start=0.1, faults__nan__duration=0.2)
    inside = [i for i in probe.imu if 0.1 - 1e-9 <= walk(i) < 0.3 - 1e-9]
    outside = [i for i in probe.imu if not 0.1 - 1e-9 <= walk(i) < 0.3 - 1e-9]
    assert len(inside) == 40 and outside
    for i in inside:
        a = i.linear_acceleration
        assert math.isnan(a.x) and math.isnan(a.y) and math.isnan(a.z) and math.isnan(i.angular_velocity.z)
        assert i.orientation_covariance[0] == -1.0  # only the values are corrupted
    assert all(math.isfinite(i.linear_acceleration.z) for i in outside)
    assert all(math.isfinite(f.wrench.force.x) for f in probe.force)


def test_nan_wheel_states_reach_the_controller_and_it_can_recover() -> None:
    _, ans, counts = run(0.4, faults__nan__topic='wheel_states', faults__nan__start=0.1,
                         faults__nan__duration=0.1)
    bad = [w for w in ans.received if any(math.isnan(v) for v in (*w.position, *w.velocity, *w.effort))]
    assert len(bad) == 20 and all(0.1 - 1e-9 <= walk(w) < 0.2 - 1e-9 for w in bad)
    assert counts['lock_step_timeouts'] == 0  # NaN samples are still answered (by a zero command here)


def test_stuck_encoder_freezes_one_wheel_then_recovers() -> None:
    probe, _, _ = run(0.8, faults__stuck_encoder__wheel='wheel_right', faults__stuck_encoder__start=0.4,
                      faults__stuck_encoder__duration=0.2)
    inside = [w for w in probe.wheel if 0.4 - 1e-9 <= walk(w) < 0.6 - 1e-9]
    before = [w for w in probe.wheel if walk(w) < 0.4 - 1e-9]
    after = [w for w in probe.wheel if walk(w) >= 0.6 - 1e-9]
    assert len(inside) == 40
    frozen = inside[0].position[0]
    assert all(w.position[0] == frozen and w.velocity[0] == 0.0 for w in inside)
    # the left wheel goes on counting, the walker moves
    assert inside[-1].position[1] > inside[0].position[1] and all(w.velocity[1] > 0.0 for w in inside)
    assert before[-1].velocity[0] > 0.0
    # after the window the right wheel reads its true angle again, which moved on meanwhile
    assert after[0].position[0] > frozen and after[0].velocity[0] > 0.0
    assert abs(after[0].position[0] - after[0].position[1]) < 1e-6  # straight ahead: both wheels equal


def test_delay_holds_messages_back_by_the_delay_and_loses_none() -> None:
    _, ans, counts = run(0.6, faults__delay__topic='wheel_states', faults__delay__delay=0.02,
                         faults__delay__start=0.2, faults__delay__duration=0.2)
    times = [walk(w) for w in ans.received]
    n = round(0.6 / DT) + 1
    assert len(times) == n and all(abs(t - k * DT) < 1e-9 for k, t in enumerate(times))  # in order, none lost
    # 4 ticks (0.02 s) produced no wheel state at the window's opening: the mock went on without waiting
    assert counts['lock_step_timeouts'] == 0
    # lag = the mock's sim time when the controller got the message - its stamp
    lag = [(walk(w), at - to_sec(w.header.stamp)) for w, at in zip(ans.received, ans.received_at)]
    assert all(abs(d) < 1e-9 for t, d in lag if t < 0.2 - 1e-9)
    assert all(abs(d - 0.02) < 1e-9 for t, d in lag if 0.2 - 1e-9 <= t < 0.4 - 1e-9)
    assert all(abs(d) < 1e-9 for t, d in lag if t > 0.45)  # recovered: the line has drained


def test_reordering_swaps_messages_reproducibly() -> None:
    params = {'faults__delay__topic': 'user_force', 'faults__delay__reorder_probability': 0.4,
              'faults__delay__start': 0.1, 'faults__delay__duration': 0.3}
    probe_a, _, _ = run(0.5, **params)
    probe_b, _, _ = run(0.5, **params)
    a = [walk(f) for f in probe_a.force]
    b = [walk(f) for f in probe_b.force]
    assert a == b  # seeded
    swaps = [(x, y) for x, y in itertools.pairwise(a) if y < x]
    assert len(swaps) >= 5 and all(0.1 - 1e-9 <= y < 0.4 for _, y in swaps)
    assert sorted(a) == sorted(k * DT for k in range(round(0.5 / DT) + 1)) or len(a) == len(set(a))
    assert all(abs(t - k * DT) < 1e-9 for k, t in enumerate(sorted(a)))
