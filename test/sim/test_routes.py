"""Routes from the command line: --start and --goal for sim and walk, the params file's planner route, exit codes."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from walkassist_ros.cli import main
from walkassist_ros.control.path import Pose2D
from walkassist_ros.sim.walk import Scenario, run_walk


def test_a_start_at_the_goal_is_reached_at_once() -> None:
    """run_walk from the goal itself: reached at walk time 0, not a time-out."""
    pose = Pose2D(1.0, 2.0, 0.5)
    result = run_walk(Scenario('here', pose, pose))
    assert result.goal_reached and result.duration == 0.0 and result.message == 'goal reached'
    assert result.final_error == {'x': 0.0, 'y': 0.0, 'theta': 0.0}


def test_sim_reaches_a_goal_off_the_paper_routes(capsys: pytest.CaptureFixture[str]) -> None:
    """Sim --goal 8,3,0: the goal is reached (exit 0) within a centimetre, heading within 0.01 rad."""
    assert main(['sim', '--goal', '8,3,0', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['goal_reached'] is True and out['scenario'] == 'route'
    assert out['waypoints'][-1] == [8.0, 3.0, 0.0]
    assert math.hypot(out['final_error']['x'], out['final_error']['y']) < 0.01
    assert abs(out['final_error']['theta']) < 0.01


def test_sim_start_and_goal_and_the_start_at_the_goal(capsys: pytest.CaptureFixture[str]) -> None:
    """--start moves the start; --start equal to --goal is reached at once (exit 0)."""
    assert main(['sim', '--start', '1,0,1.5707963267948966', '--goal', '4,5,0', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['goal_reached'] is True and out['waypoints'][-1] == [4.0, 5.0, 0.0]
    assert main(['sim', '--start', '2,2,0', '--goal', '2,2,0', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['goal_reached'] is True and out['duration'] == 0.0


def test_the_params_files_planner_route_is_the_sim_route(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A planner section with goal.enabled and goal.* gives sim its goal; --goal overrides it."""
    p = tmp_path / 'route.yaml'
    p.write_text('planner:\n  ros__parameters:\n    goal:\n      enabled: true\n      x: 5.0\n      y: 4.0\n'
                 '      theta: 0.0\n', encoding='utf-8')
    assert main(['sim', '--params', str(p), '--json']) == 0
    assert json.loads(capsys.readouterr().out)['waypoints'][-1] == [5.0, 4.0, 0.0]
    assert main(['sim', '--params', str(p), '--goal', '6,6,1.5707963267948966', '--json']) == 0
    assert json.loads(capsys.readouterr().out)['waypoints'][-1] == [6.0, 6.0, pytest.approx(math.pi / 2)]


def test_walk_reaches_a_goal_off_the_paper_routes() -> None:
    """Walk --goal 8,3,0 (the node graph, topic-level mock; its own process): reached, exit 0."""
    proc = subprocess.run([sys.executable, '-m', 'walkassist_ros.cli', 'walk', '--goal', '8,3,0', '--hardware',
                           'topics', '--no-compare', '--json'], capture_output=True, text=True, timeout=600,
                          env=dict(os.environ), check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout)
    assert out['goal_reached'] is True and out['waypoints'][-1] == [8.0, 3.0, 0.0]
    assert math.hypot(out['final_error']['x'], out['final_error']['y']) < 0.05


def test_walk_from_the_goal_is_reached_at_once(capsys: pytest.CaptureFixture[str]) -> None:
    """Walk with the start at the goal: reached at once, exit 0, without a time-out."""
    assert main(['walk', '--start', '1,1,0', '--goal', '1,1,0', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['goal_reached'] is True and out['duration'] == 0.0
