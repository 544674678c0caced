"""The whole graph through the CAN layer in one process: the S-shaped run reaches the goal.

mock_hardware answers on a python-can virtual bus (a channel of this test alone) as the drives
and sensors would (WalkerEmulator at the DBC rates, the drives' watchdog); the real wheel_drives,
force_sensor and slope_sensor (``source: can``) decode the frames; planner and mpc_controller
guide, on simulated time in lock-step over the bus (docs/nodes.md, "CAN").

Tolerances, and why they are looser than the topic-level graph's in test_graph.py:

- final error: |x|, |y| <= 1e-3 m, |theta| <= 1e-3 rad (the same bar as the library and the
  topic-level graph: quantisation on the bus is far below it);
- mean speed, duration and user energy within 3 %, max turn rate within 5 %: the frames run at their
  DBC rate of 100 Hz (the topic mock at 200 Hz), so each torque is held for 10 ms, and the
  values are quantised as the DBC scales them (4096 counts/rev, 1e-3 rad/s, 1e-3 N m); the
  duration follows the mean speed over the same path (measured: 31.65 s against 32.12 s, 1.5 %
  shorter, with the mean speed 1.6 % higher; a bar of 2 periods, 0.47 s, was too close to it);
- the odometry within 5 mm of the true pose.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip('rclpy')

from walkassist_ros.control.params import load_config  # noqa: E402
from walkassist_ros.session.can_graph import unique_channel  # noqa: E402
from walkassist_ros.sim.walk import run_walk  # noqa: E402


def _last_governor_report(bag: str | None) -> dict[str, str]:
    """The key-values of the last 'wheel_drives: governor' status recorded in the session."""
    from walkassist_ros.bag.reader import Reader

    assert bag is not None
    found: dict[str, str] = {}
    with Reader(bag) as reader:
        for m in reader.messages(['/diagnostics']):
            for s in reader.deserialize(m).status:
                if s.name == 'wheel_drives: governor':
                    found = {kv.key: kv.value for kv in s.values}
    assert found, 'no governor report on /diagnostics'
    return found


@pytest.fixture(scope='module')
def can_run(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The S-shaped session through the CAN nodes, recorded, once for the module's tests."""
    from walkassist_ros.session.graph import run_graph

    return run_graph('s_shape', executor='events', timeout=120.0, channel=unique_channel('test-graph'),
                     hardware='can', record=tmp_path_factory.mktemp('can_graph') / 'session')


@pytest.fixture(scope='module')
def replayed(can_run: Any, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The recorded session replayed through the controller in the recorded order."""
    from walkassist_ros.session.replay import replay

    return replay(can_run.bag, out=tmp_path_factory.mktemp('can_replay') / 'replay')


def test_s_shape_through_the_can_nodes_reaches_the_goal(can_run: Any) -> None:
    """The goal within 1 mm and 1 mrad on the true pose, the odometry within 5 mm of it."""
    r = can_run
    assert r.goal_reached, r.message
    assert abs(r.final_error['x']) <= 1e-3
    assert abs(r.final_error['y']) <= 1e-3
    assert abs(r.final_error['theta']) <= 1e-3
    assert r.path is not None and len(r.path.waypoints) == 3
    assert math.hypot(r.odom_error['x'], r.odom_error['y']) <= 5e-3


def test_the_can_run_has_the_library_s_figures(can_run: Any) -> None:
    """Duration, mean speed and energy within 3 %, turn rate within 5 % of walkassist sim's."""
    r = can_run
    sim = run_walk('s_shape', load_config())
    assert r.duration == pytest.approx(sim.duration, rel=0.03)
    assert r.mean_speed == pytest.approx(sim.mean_speed, rel=0.03)
    assert r.max_turn_rate == pytest.approx(sim.max_turn_rate, rel=0.05)
    assert r.user_energy == pytest.approx(sim.user_energy, rel=0.03)


def test_every_can_node_ends_healthy(can_run: Any) -> None:
    """The drivers got frames, the drives commands, nothing timed out, nothing above OK at the end."""
    r = can_run
    levels = {name: (lvl, msg) for name, lvl, msg in r.diagnostics}
    for name in ('wheel_drives: drive', 'wheel_drives: command', 'force_sensor: device', 'slope_sensor: device'):
        assert levels[name][0] == 0, (name, levels[name])
    assert levels['wheel_drives: safe_state'][0] == 0
    assert 'mock_hardware: lock_step' not in levels or levels['mock_hardware: lock_step'][0] == 0
    bad = [d for d in r.diagnostics if d[1] >= 2]
    assert not bad, bad


def test_the_governor_leaves_nominal_commands_alone(can_run: Any) -> None:
    """The safety governor sat in front of the drives and clipped (almost) none of the nominal commands."""
    gov = _last_governor_report(can_run.bag)
    assert int(gov['governed']) > 2500  # the last report, up to 1 s before the end
    assert int(gov['clipped']) <= 0.001 * int(gov['governed']), gov  # measured: 0 of ~3,200


def test_the_session_replays_in_the_recorded_order(replayed: Any) -> None:
    """In the recorded order (the receive threads race; the recorder saw nearly the controller's) commands agree."""
    assert replayed.order == 'recorded'
    cmd = replayed.comparison('wheel_torque_cmd')
    assert cmd is not None and cmd.matched == cmd.recorded > 3000
    assert cmd.diverged <= 0.05 * cmd.recorded  # measured: 14-19 of ~3,160, by at most 5e-4 N m
    odom = replayed.comparison('odom')
    assert odom is not None and odom.max_diff == 0.0  # odometry depends on the wheel states alone


def test_the_contract_order_is_the_wrong_evidence_here(can_run: Any, replayed: Any, tmp_path: Path) -> None:
    """Replayed in the topic-level mock's order, nearly every command differs."""
    from walkassist_ros.session.replay import replay

    cmd = replayed.comparison('wheel_torque_cmd')
    contract = replay(can_run.bag, out=tmp_path / 'contract', order='contract').comparison('wheel_torque_cmd')
    assert contract is not None and contract.diverged > 10 * max(cmd.diverged, 1)


def test_s_shape_through_cia402_drives_reaches_the_goal() -> None:
    """``walk --hardware cia402``: the same run with CANopen CiA 402 drives, within the same tolerances.

    The drives are brought up by SDO before the walk; each torque reaches the wheel one SYNC later
    than on the DBC path (synchronous RPDOs), quantised to 1 per mille of the rated torque
    (2 mN m at the wheel with the defaults). Measured: 31.88 s, 0.283 m/s, 0.213 rad/s, 89.96 J.
    """
    from walkassist_ros.session.graph import run_graph

    r = run_graph('s_shape', executor='events', timeout=120.0, channel=unique_channel('test-cia402'),
                  hardware='cia402')
    assert r.goal_reached, r.message
    assert r.hardware == 'cia402'
    assert abs(r.final_error['x']) <= 1e-3
    assert abs(r.final_error['y']) <= 1e-3
    assert abs(r.final_error['theta']) <= 1e-3
    assert math.hypot(r.odom_error['x'], r.odom_error['y']) <= 5e-3
    sim = run_walk('s_shape', load_config())
    assert r.duration == pytest.approx(sim.duration, rel=0.03)
    assert r.mean_speed == pytest.approx(sim.mean_speed, rel=0.03)
    assert r.max_turn_rate == pytest.approx(sim.max_turn_rate, rel=0.05)
    assert r.user_energy == pytest.approx(sim.user_energy, rel=0.03)
    levels = {name: (lvl, msg) for name, lvl, msg in r.diagnostics}
    for name in ('wheel_drives: drive', 'wheel_drives: command', 'wheel_drives: safe_state',
                 'wheel_drives: can/drive_right', 'wheel_drives: can/drive_left', 'force_sensor: device',
                 'slope_sensor: device'):
        assert levels[name][0] == 0, (name, levels[name])
    assert 'mock_hardware: lock_step' not in levels or levels['mock_hardware: lock_step'][0] == 0
    bad = [d for d in r.diagnostics if d[1] >= 1 and d[0] != 'mock_hardware: lock_step']
    assert not bad, bad  # not even a WARN: the sensors ignore the CANopen ids


@pytest.mark.parametrize(('sim_time', 'protocol', 'synchronous'), [
    (True, 'dbc', True), (False, 'dbc', False), (True, 'cia402', False)])
def test_the_graph_s_channel_is_synchronous_on_simulated_time(sim_time: bool, protocol: str,
                                                              synchronous: bool) -> None:
    """On simulated time with DBC drives the nodes' frames go in the sender's thread; the channel is forgotten after."""
    from walkassist_ros.can.inprocess import InProcessBus, is_synchronous
    from walkassist_ros.control.path import Pose2D
    from walkassist_ros.session.can_graph import build_can_hardware

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    hw = None
    try:
        hw = build_can_hardware(ctx, load_config(), Pose2D(0.0, 0.0, 0.0), channel=unique_channel('test-sync'),
                                sim_time=sim_time, protocol=protocol)
        assert is_synchronous(hw.channel) is synchronous
        bus = hw.driver.can_drive.link._bus  # noqa: SLF001
        assert isinstance(bus, InProcessBus) and bus.synchronous is synchronous
    finally:
        if hw is not None:
            for node in hw.nodes:
                node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert not is_synchronous(hw.channel)
