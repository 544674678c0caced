"""Tests of the walkassist command."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from walkassist_ros.cli import main


def test_sim_json_has_the_documented_keys(capsys: pytest.CaptureFixture[str]) -> None:
    """`walkassist sim --json` prints one object with the issue's keys."""
    assert main(['sim', '--scenario', 's_shape', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ('scenario', 'mode', 'waypoints', 'goal_reached', 'final_error', 'mean_speed', 'max_turn_rate',
                'duration', 'user_energy', 'user_energy_brakes_only', 'mpc_step_ms'):
        assert key in out
    assert set(out['final_error']) == {'x', 'y', 'theta'}
    assert set(out['mpc_step_ms']) == {'mean', 'p50', 'p99'}
    assert out['goal_reached'] is True
    assert len(out['waypoints']) == 3 and len(out['waypoints'][0]) == 3


def test_sim_table_log_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The table names the paper's figures; --log writes CSV at >= 100 Hz; --plot writes three PNGs."""
    log = tmp_path / 'run.csv'
    assert main(['sim', '--scenario', 'turn_around', '--log', str(log), '--plot', str(tmp_path / 'fig')]) == 0
    text = capsys.readouterr().out
    assert 'paper' in text and 'mean speed' in text
    with log.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ['t', 'x', 'y', 'z', 'theta', 'v', 'omega', 'tau_r', 'tau_l', 'K_r', 'K_l', 'F']
    t = [float(r[0]) for r in rows[1:]]
    assert max(b - a for a, b in zip(t, t[1:])) <= 0.01 + 1e-9
    assert sorted(p.name for p in (tmp_path / 'fig').iterdir()) == ['path.png', 'states.png', 'torques.png']


def test_passive_mode_reports_the_stall(capsys: pytest.CaptureFixture[str]) -> None:
    """Brakes only: the walker stalls; exit 1, the JSON says so and stderr gives the stall message."""
    assert main(['sim', '--mode', 'passive', '--json']) == 1
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out['stalled'] is True and out['goal_reached'] is False
    assert out['user_energy_brakes_only'] == out['user_energy']
    assert captured.err.strip() == f'walkassist sim: goal not reached: {out["message"]}'
    assert 'cannot move the walker' in out['message']


def test_bad_params_file_is_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A bad parameter file exits 2 with the parameter named."""
    p = tmp_path / 'p.yaml'
    p.write_text('/**:\n  ros__parameters:\n    robot:\n      mass: -3\n')
    assert main(['sim', '--params', str(p)]) == 2
    err = capsys.readouterr().err
    assert 'robot.mass' in err and str(p) in err and len(err.splitlines()) == 1


def test_bad_noise_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    """A force noise outside [0, 1) is a usage error: one line, exit 2."""
    assert main(['sim', '--force-noise', '1.5']) == 2
    assert capsys.readouterr().err.strip().endswith("the force noise must be a fraction in [0, 1), got '1.5'")
