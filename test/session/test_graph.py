"""The whole graph in one process on simulated time: planner, mpc_controller and mock_hardware.

The S-shaped run of the paper through the nodes must agree with ``walkassist sim``
(``run_walk``), which runs the same library in a plain loop. The tolerances, and why
they are not zero (docs/nodes.md, "Graph vs walkassist sim"):

- final error: both |x|, |y| <= 1e-3 m and |theta| <= 1e-3 rad (the issue's bar for the library);
- duration within 4 guidance periods (1 s, 3 %): the route reaches the controller a few
  samples after t = 0 in the graph, the slope comes from the filtered imu (a lag of 0.05 s),
  and the arrival is planned by the MPC;
- mean speed and user energy within 2 %, max turn rate within 5 %: the drives hold each
  torque command for a sample (200 Hz) while run_walk evaluates law (13) at every RK4
  stage, and the graph's guidance sees the odometry, not the true pose;
- the odometry (the pose the controller guides with) within 5 mm of the true pose;
- user_energy_brakes_only - user_energy = m g (z_end - z_start) within 1 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from walkassist_ros.control.params import load_config  # noqa: E402
from walkassist_ros.session.graph import GraphResult, run_graph  # noqa: E402
from walkassist_ros.sim.walk import run_walk  # noqa: E402


@pytest.fixture(scope='module')
def s_shape(tmp_path_factory: pytest.TempPathFactory) -> GraphResult:
    return run_graph('s_shape', executor='events', timeout=120.0,
                     record=tmp_path_factory.mktemp('bags') / 'walk')


def test_the_run_is_recorded_to_a_bag(s_shape: GraphResult) -> None:
    """With record= the session lands in a complete bag with every walker topic."""
    from walkassist_ros.bag import info

    assert s_shape.bag is not None
    topics = {t.name: t.count for t in info(s_shape.bag).topics}
    for name in ('/wheel_states', '/wheel_torque_cmd', '/user_force', '/imu', '/odom', '/waypoints',
                 '/guidance_status', '/parameter_events'):
        assert topics.get(name, 0) > 0, name
    assert topics['/wheel_torque_cmd'] >= s_shape.duration * 190


def test_s_shape_reaches_the_goal_on_sim_time(s_shape: GraphResult) -> None:
    r = s_shape
    assert r.goal_reached, r.message
    assert abs(r.final_error['x']) <= 1e-3
    assert abs(r.final_error['y']) <= 1e-3
    assert abs(r.final_error['theta']) <= 1e-3
    assert r.path is not None and len(r.path.waypoints) == 3
    assert r.guidance_steps >= r.duration / 0.25 - 2  # a step every period on the node clock
    assert math.hypot(r.odom_error['x'], r.odom_error['y']) <= 5e-3
    bad = [d for d in r.diagnostics if d[1] >= 2 and not d[0].startswith('mock_hardware')]
    assert not bad, bad
    assert r.progress_warned is None and r.progress_error is None  # the progress monitor never warned
    assert [d[1] for d in r.diagnostics if d[0] == 'mpc_controller: progress'] == [0]


def test_the_mock_governor_clips_nothing_on_the_nominal_run(s_shape: GraphResult) -> None:
    """Every command of the S-shaped run is within the safety envelope (the mock's governor status, from the bag)."""
    from walkassist_ros.bag import Reader

    assert s_shape.bag is not None
    with Reader(s_shape.bag) as bag:
        statuses = [st for m in bag.messages(['/diagnostics']) for st in bag.deserialize(m).status
                    if st.name == 'mock_hardware: governor']
    assert statuses
    counts = {kv.key: kv.value for kv in statuses[-1].values}
    print(f'governor on the S-shaped run: {counts}')
    assert int(counts['governed']) > 150 * s_shape.duration and counts['clipped'] == '0'
    assert all(st.level == statuses[0].level == b'\x00' for st in statuses)


def test_s_shape_figures_agree_with_walkassist_sim(s_shape: GraphResult) -> None:
    config = load_config()
    sim = run_walk('s_shape', config)
    r = s_shape
    assert sim.goal_reached
    assert r.duration == pytest.approx(sim.duration, abs=4 * config.guidance.period)
    assert r.mean_speed == pytest.approx(sim.mean_speed, rel=0.02)
    assert r.max_turn_rate == pytest.approx(sim.max_turn_rate, rel=0.05)
    assert r.user_energy == pytest.approx(sim.user_energy, rel=0.02)
    assert r.user_energy_brakes_only - r.user_energy == pytest.approx(r.gravity_energy, rel=0.01)


def test_torques_follow_walkassist_sim_without_ringing(s_shape: GraphResult) -> None:
    """The applied torque tracks run_walk's law within 0.1 N m after the start (no ringing through the imu)."""
    sim = run_walk('s_shape', load_config())
    h = s_shape.history
    t = h[:, 0] - h[0, 0]
    for col in (7, 8):  # tau_r, tau_l
        ours = h[:, col]
        theirs = np.interp(t, sim.log['t'], sim.log['tau_r' if col == 7 else 'tau_l'])
        window = (t > 1.0) & (t < sim.duration - 1.0)
        assert np.max(np.abs(ours[window] - theirs[window])) < 0.1


def test_released_on_the_slope_brakes_to_a_standstill_and_holds() -> None:
    """The user lets go at walk time 12 s (on the slope, about y = 3 m): stop, then never roll downhill."""
    release = 12.0
    r = run_graph('s_shape', executor='events', timeout=120.0, until=release + 8.0,
                  mock_overrides=[Parameter('user.release_after', value=release)])
    h = r.history
    assert h is not None
    t0 = h[0, 0]
    t, y, z, v = h[:, 0] - t0, h[:, 2], h[:, 3], h[:, 5]
    on_slope = np.interp(release, t, z)
    assert 0.03 < on_slope < 0.27, 'the release is meant to happen on the slope'
    after = t >= release + 4.0
    assert np.all(np.abs(v[after]) < 1e-3), 'not at a standstill 4 s after the release'
    y_stop = y[np.argmax(after)]
    assert np.all(y[after] >= y_stop - 1e-4), 'the walker rolled back downhill'
    assert np.all(np.diff(y[t >= release]) >= -1e-6), 'the walker moved downhill while braking'
    levels = {name: (lvl, msg) for name, lvl, msg in r.diagnostics}
    assert 'mpc_controller: guidance' in levels
