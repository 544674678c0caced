"""The plant's parameters apart from the model's: one mock_hardware file for the mock and walkassist sim."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from walkassist_ros.cli import main
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config
from walkassist_ros.session.paramfiles import load_plant
from walkassist_ros.sim.plant_params import plant_from_values

MODEL = Config()
REPO = Path(__file__).resolve().parents[2]


def _file(tmp_path: Path, body: str) -> Path:
    path = tmp_path / 'plant.yaml'
    path.write_text('/**:\n  ros__parameters:\n' + ''.join(f'    {line}\n' for line in body.splitlines()))
    return path


def test_zero_and_missing_values_are_the_model() -> None:
    """plant.robot.* = 0 (the default) and plant.terrain.kind '' take the controller's model."""
    plant = plant_from_values({}, MODEL)
    assert plant.robot == MODEL.robot and plant.terrain is None and plant.differs(MODEL.robot) == {}
    assert plant.user.mean == 10.0 and math.isinf(plant.user.release_after)


def test_the_plant_robot_terrain_and_user_are_its_own() -> None:
    """Every plant.robot.* key, a terrain of its own and the user's push are taken."""
    plant = plant_from_values({'plant.robot.mass': 39, 'plant.robot.wheel_radius': 0.0635,
                               'plant.robot.half_track': 0.3, 'plant.robot.inertia_33': 6.0,
                               'plant.terrain.kind': 'sigmoid', 'plant.terrain.height': 0.36,
                               'user.mean': 7.0, 'user.release_after': 12.0}, MODEL)
    assert plant.differs(MODEL.robot) == {'mass': (39.0, 30.0), 'inertia_33': (6.0, 5.22),
                                          'wheel_radius': (0.0635, 0.0605), 'half_track': (0.3, 0.295)}
    assert plant.terrain_config == {'kind': 'sigmoid', 'height': 0.36, 'steepness': 2.0, 'center': 3.0}
    assert plant.user.mean == 7.0 and plant.user.release_after == 12.0
    flat = plant_from_values({'plant.terrain.kind': 'flat'}, MODEL)
    assert flat.terrain is not None and flat.terrain.eval_scalar(3.0)[1] == 0.0


def test_half_track_scale_still_works_but_not_with_the_new_key() -> None:
    """The deprecated plant.half_track_scale scales the model's track; with plant.robot.half_track it is refused."""
    plant = plant_from_values({'plant.half_track_scale': 1.03}, MODEL)
    assert plant.robot.half_track == pytest.approx(0.295 * 1.03)
    with pytest.raises(ParameterError, match='give plant.robot.half_track'):
        plant_from_values({'plant.half_track_scale': 1.03, 'plant.robot.half_track': 0.3}, MODEL)


@pytest.mark.parametrize(('name', 'value', 'words'), [
    ('plant.robot.mass', math.nan, 'plant.robot.mass must be a finite number'),
    ('plant.robot.mass', math.inf, 'plant.robot.mass must be a finite number'),
    ('plant.robot.mass', -5.0, r'plant.robot.mass must lie in \[0, 1000\] kg'),
    ('plant.robot.mass', 0.5, 'plant.robot.mass must be 0 \\(the model\\) or lie in \\[1, 1000\\] kg'),
    ('plant.robot.wheel_radius', 5.0, 'plant.robot.wheel_radius must lie in'),
    ('plant.robot.half_track', 'wide', 'plant.robot.half_track must be a finite number'),
    ('plant.robot.mass', True, 'plant.robot.mass must be a finite number'),
    ('plant.terrain.kind', 'hilly', 'plant.terrain.kind must be one of'),
    ('plant.terrain.height', 1e9, 'plant.terrain.height must lie in'),
    ('user.period', 0.0, 'user.period must lie in'),
    ('user.mean', math.nan, 'user.mean must be a finite number'),
])
def test_every_value_is_checked(name: str, value: object, words: str) -> None:
    """Wrong type, NaN, inf, out of bounds: ParameterError naming the parameter."""
    with pytest.raises(ParameterError, match=words):
        plant_from_values({name: value}, MODEL)


def test_a_table_terrain_needs_its_file(tmp_path: Path) -> None:
    """Kind table without a file, or with a missing one, is refused by name."""
    with pytest.raises(ParameterError, match='plant.terrain.file must name a CSV'):
        plant_from_values({'plant.terrain.kind': 'table'}, MODEL)
    with pytest.raises(ParameterError, match='plant.terrain'):
        plant_from_values({'plant.terrain.kind': 'table', 'plant.terrain.file': str(tmp_path / 'no.csv')}, MODEL)


def test_a_plant_file_is_read_with_ros_rules(tmp_path: Path) -> None:
    """The file of the mock (ROS 2 layout, rcl's parser): unknown names refused with a hint, no plant: refused."""
    plant = load_plant(_file(tmp_path, 'plant:\n  robot:\n    mass: 48.0\nuser:\n  mean: 7.0'), MODEL)
    assert plant.robot.mass == 48.0 and plant.user.mean == 7.0
    with pytest.raises(ParameterError, match="did you mean 'plant.robot.mass'"):
        load_plant(_file(tmp_path, 'plant:\n  robot:\n    mas: 48.0'), MODEL)
    with pytest.raises(ParameterError, match='no plant.\\* or user.\\* parameters'):
        load_plant(_file(tmp_path, 'rate: 400.0'), MODEL)
    with pytest.raises(ParameterError, match='plant.robot.mass must be a finite number, got nan'):
        load_plant(_file(tmp_path, 'plant:\n  robot:\n    mass: .nan'), MODEL)


def test_sim_walks_the_plant_of_the_file(capsys: pytest.CaptureFixture[str]) -> None:
    """`walkassist sim --plant-params config/plant_heavy.yaml`: a 39 kg walker, the estimate finds it, goal reached."""
    assert main(['sim', '--plant-params', str(REPO / 'config' / 'plant_heavy.yaml'), '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['plant']['robot'] == {'mass': {'plant': 39.0, 'model': 30.0}}
    assert out['goal_reached'] is True and out['mass_estimate'] == pytest.approx(39.0, abs=0.1)
    # the work against gravity is the heavier walker's: m g dz with 39 kg
    nominal = main(['sim', '--json'])
    assert nominal == 0
    base = json.loads(capsys.readouterr().out)
    assert out['m_g_dz'] == pytest.approx(base['m_g_dz'] * 39.0 / 30.0, rel=1e-3)


def test_sim_with_a_bad_plant_file_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A NaN in the plant file: exit 2, one line naming the file and the parameter."""
    assert main(['sim', '--plant-params', str(_file(tmp_path, 'plant:\n  robot:\n    mass: .nan'))]) == 2
    err = capsys.readouterr().err.strip()
    assert '\n' not in err and 'plant.yaml: plant.robot.mass must be a finite number, got nan' in err
