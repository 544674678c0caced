"""walkassist calibrate end to end: a simulated session bag, the estimate, the parameter file; bad input."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from walkassist_ros.cli import main
from walkassist_ros.control.params import Config
from walkassist_ros.rosparams import node_parameters, parse_file
from walkassist_ros.session.calibrate import write_session
from walkassist_ros.session.paramfiles import load_config
from walkassist_ros.sim.calibration_session import CalibrationRoute, simulate_session

CFG = Config()
R, B = CFG.robot.wheel_radius, CFG.robot.half_track
PLANT = dataclasses.replace(CFG.robot, wheel_radius=1.05 * R, half_track=1.03 * B)


@pytest.fixture(scope='module')
def session_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short simulated session (1.5 m out and back, about-turns) of the worn walker, via the CLI."""
    bag = tmp_path_factory.mktemp('calib') / 'session'
    assert main(['calibrate', '--simulate', str(bag), '--length', '1.5', '--wheel-radius-scale', '1.05',
                 '--half-track-scale', '1.03']) == 0
    return bag


def test_round_trip_writes_the_calibrated_parameter_file(session_bag: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """Bag -> estimate -> parameter file: r and b within their stated 3 sigma, the rest of the model kept."""
    capsys.readouterr()
    out = tmp_path / 'calibrated.yaml'
    assert main(['calibrate', str(session_bag), '-o', str(out), '--json']) == 0
    summary = json.loads(capsys.readouterr().out)
    config = load_config(out)
    assert abs(config.robot.wheel_radius - PLANT.wheel_radius) <= 3.0 * summary['wheel_radius_std']
    assert abs(config.robot.half_track - PLANT.half_track) <= 3.0 * summary['half_track_std']
    assert config.robot.mass == CFG.robot.mass and config.guidance == CFG.guidance
    odom = node_parameters(parse_file(out), 'mpc_controller')
    assert odom['odom.wheel_radius_std'] == summary['wheel_radius_std'] > 0.0
    assert odom['odom.half_track_std'] == summary['half_track_std'] > 0.0
    # the table, and a second run refuses to replace the file
    assert main(['calibrate', str(session_bag), '-o', str(out)]) == 2
    assert 'exists; pass --overwrite' in capsys.readouterr().err
    assert main(['calibrate', str(session_bag)]) == 0
    text = capsys.readouterr().out
    assert 'wheel radius' in text and '+5.0' in text


def test_sim_takes_the_pose_from_odometry(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The sim with --pose odometry reports where the controller believed it ended, beside the truth."""
    assert main(['sim', '--scenario', 'turn_around', '--pose', 'odometry', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['pose'] == 'odometry' and math.hypot(*list(out['believed_error'].values())[:2]) < 0.01
    assert out['odometry']['distance'] > 1.0


def _bag_without_truth(path: Path) -> Path:
    s = simulate_session(PLANT, CalibrationRoute(length=1.0))
    write_session(dataclasses.replace(s, truth_ns=s.truth_ns[:0], truth=s.truth[:0], truth_twist=s.truth_twist[:0]),
                  path)
    return path


def _straight_bag(path: Path) -> Path:
    return write_session(simulate_session(PLANT, CalibrationRoute(length=3.0, turn=0.0)), path)


def _corrupt_bag(path: Path) -> Path:
    write_session(simulate_session(PLANT, CalibrationRoute(length=1.0)), path)
    mcap = next(path.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    (path / 'metadata.yaml').unlink()
    return path


@pytest.mark.parametrize(('make', 'extra', 'words'), [
    (_bag_without_truth, [], 'no topic ground_truth'),
    (_straight_bag, [], 'half track needs at least 1 rad of turning'),
    (_corrupt_bag, [], 'walkassist bag recover'),
    (_straight_bag, ['--truth-topic', 'wheel_states'], 'a ground truth is one of'),
    (_straight_bag, ['--start-pose', '0,0,1.5708'], 'one --start-pose and one --end-pose per BAG'),
], ids=['no-truth', 'no-turns', 'corrupt', 'truth-type', 'pose-count'])
def test_bad_sessions_are_one_clear_line(make: object, extra: list[str], words: str, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A bag without ground truth, without turns, corrupt, or a bad option: exit 2 and the reason, no parameter file."""
    bag = make(tmp_path / 'bag')  # type: ignore[operator]
    out = tmp_path / 'out.yaml'
    assert main(['calibrate', str(bag), '-o', str(out), *extra]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1 and 'Traceback' not in err, err
    assert not out.exists()


def test_wheel_states_without_positions_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Speeds only (no JointState.position): the calibration needs the encoder positions."""
    s = simulate_session(PLANT, CalibrationRoute(length=1.0))
    bag = tmp_path / 'speeds'
    write_session(dataclasses.replace(s, positions=s.positions[:, :0]), bag)
    assert main(['calibrate', str(bag)]) == 2
    assert 'carry no positions' in capsys.readouterr().err


def test_exactly_one_use(capsys: pytest.CaptureFixture[str]) -> None:
    """No bag, --simulate or --routes: a usage error naming the three."""
    assert main(['calibrate']) == 2
    assert '--simulate BAG, or --routes' in capsys.readouterr().err


def _first_leg(route: CalibrationRoute, done: object) -> tuple[object, tuple[float, ...], tuple[float, ...]]:
    """The session of ``route`` cut where ``done(truth row)`` first holds; its start and end poses."""
    s = simulate_session(PLANT, route)
    k = next(i for i, row in enumerate(s.truth) if done(row))  # type: ignore[operator]
    n = int((s.truth_ns[k] - s.wheel_ns[0]) // 5_000_000) + 41  # and the pause after it
    cut = dataclasses.replace(s, wheel_ns=s.wheel_ns[:n], positions=s.positions[:n], speeds=s.speeds[:n],
                              truth_ns=s.truth_ns[:0], truth=s.truth[:0], truth_twist=s.truth_twist[:0])
    pose = (lambda row: (float(row[0]), float(row[1]), math.remainder(float(row[3]), 2.0 * math.pi)))  # as measured
    return cut, pose(s.truth[0]), pose(s.truth[k + 8])


def test_measured_end_poses_from_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """On the floor, UMBmark style: a 6 m straight run and two turns on the spot, start and end poses given."""
    run, run_start, run_end = _first_leg(CalibrationRoute(length=6.0, turn=0.0), lambda row: row[1] >= 6.0 - 1e-9)
    spin, spin_start, spin_end = _first_leg(CalibrationRoute(length=0.0, turn=4.0 * math.pi),
                                            lambda row: row[3] - math.pi / 2 >= 4.0 * math.pi - 1e-9)
    bags = [write_session(run, tmp_path / 'run'), write_session(spin, tmp_path / 'spin')]
    text = lambda pose: ','.join(f'{v:.6f}' for v in pose)  # noqa: E731 - as measured with a tape: 1 um
    args = ['calibrate', *map(str, bags), '--start-pose', text(run_start), '--end-pose', text(run_end),
            '--start-pose', text(spin_start), '--end-pose', text(spin_end), '--measurement-std', '0.002,0.003',
            '--json']
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['distance_rows'] == 1 and out['turn_rows'] == 2
    assert abs(out['wheel_radius'] - PLANT.wheel_radius) <= 3.0 * out['wheel_radius_std']
    assert abs(out['half_track'] - PLANT.half_track) <= 3.0 * out['half_track_std']
    assert out['half_track_std'] < 0.001
