"""The node graph with a walker heavier than the model: the controller's load estimate gets it to the goal."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from rclpy.parameter import Parameter

from walkassist_ros.bag import Reader
from walkassist_ros.session.graph import run_graph


@pytest.fixture(scope='module')
def heavy(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, Path]:
    """The S-shaped route with mock_hardware's plant at 1.3 x the model's 30 kg, recorded."""
    bag = tmp_path_factory.mktemp('load') / 'heavy'
    r = run_graph('s_shape', executor='events', timeout=300.0, record=bag,
                  mock_overrides=[Parameter('plant.robot.mass', value=39.0)])
    return r, Path(str(r.bag))


def _statuses(bag: Path, name: str) -> list:
    with Reader(bag) as reader:
        return [st for m in reader.messages(['/diagnostics']) for st in reader.deserialize(m).status
                if st.name == name]


def test_a_heavier_walker_reaches_the_goal_through_the_nodes(heavy: tuple) -> None:
    """mpc_controller with mock_hardware's 39 kg plant: the goal within 0.05 m on the true pose."""
    r, _ = heavy
    assert r.goal_reached, r.message
    assert math.hypot(r.final_error['x'], r.final_error['y']) < 0.05


def test_the_session_bag_shows_the_estimate(heavy: tuple) -> None:
    """The controller's load status and guidance_status carry the estimate: about 39 kg at the end."""
    _, bag = heavy
    load = _statuses(bag, 'mpc_controller: load')
    assert load
    values = {kv.key: kv.value for kv in load[-1].values}
    assert float(values['mass_estimate']) == pytest.approx(39.0, abs=0.5)
    assert float(values['mass_applied']) == pytest.approx(38.5, abs=0.5)
    with Reader(bag) as reader:
        status = [reader.deserialize(m) for m in reader.messages(['/guidance_status'])]
    masses = [float(kv.value) for st in status for kv in st.values if kv.key == 'mass']
    assert masses[0] == 30.0 and masses[-1] == pytest.approx(38.5, abs=0.5)


def test_the_governor_allows_the_announced_load_and_clips_nothing(heavy: tuple) -> None:
    """The mock's governor takes the controller's announced mass: no command of the heavy walk is clipped."""
    _, bag = heavy
    statuses = _statuses(bag, 'mock_hardware: governor')
    counts = {kv.key: kv.value for kv in statuses[-1].values}
    assert int(counts['governed']) > 1000 and counts['clipped'] == '0'
