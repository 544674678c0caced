"""Tests of the parameter sets and the YAML loader."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import (
    DEFAULT_CONFIG,
    Config,
    GuidanceParams,
    IndexEvaluation,
    Mode,
    RobotParams,
    config_from_mapping,
    load_config,
)


def test_defaults_are_section_vii() -> None:
    """The defaults are the paper's Section VII values."""
    r, g = RobotParams(), GuidanceParams()
    assert (r.mass, r.inertia_11, r.inertia_22, r.inertia_33, r.inertia_13) == (30.0, 2.61, 2.61, 5.22, 1.74)
    assert (r.wheel_radius, r.half_track) == (0.0605, 0.295)
    assert (g.period, g.v_bar, g.omega_bar, g.force_tol, g.v_tol) == (0.25, 0.3, 0.3, 0.1, 0.03)
    assert (g.p_min, g.p_max, g.beta, g.rho_d, g.rho_i) == (0.1, 0.3, 0.95, 0.98, 1.02)


def test_package_yaml_matches_defaults() -> None:
    """config/walkassist.yaml holds the same values as the dataclass defaults."""
    cfg = load_config(DEFAULT_CONFIG)
    assert cfg.robot == RobotParams()
    assert cfg.guidance == GuidanceParams()
    assert cfg.mode is Mode.ACTIVE
    assert cfg.terrain['kind'] == 'sigmoid'


@pytest.mark.parametrize(('section', 'key', 'value', 'match'), [
    ('robot', 'mass', 0.0, 'robot.mass'),
    ('robot', 'wheel_radius', -0.1, 'robot.wheel_radius'),
    ('robot', 'inertia_33', math.nan, 'robot.inertia_33'),
    ('guidance', 'rho_d', 1.0, 'guidance.rho_d'),
    ('guidance', 'rho_i', 0.9, 'guidance.rho_i'),
    ('guidance', 'beta', 0.4, 'guidance.beta'),
    ('guidance', 'period', 0.0, 'guidance.period'),
    ('guidance', 'max_iterations', 0, 'guidance.max_iterations'),
    ('guidance', 'index_evaluation', 'sometimes', 'guidance.index_evaluation'),
    ('guidance', 'waypoint_turn_rate', 'fast', 'guidance.waypoint_turn_rate'),
])
def test_invalid_values_name_the_parameter(section: str, key: str, value: object, match: str) -> None:
    """An invalid value is refused with the parameter's name."""
    with pytest.raises(ParameterError, match=match):
        config_from_mapping({section: {key: value}})


def test_p_min_above_p_max_is_refused() -> None:
    """p_min > p_max is refused."""
    with pytest.raises(ParameterError, match='p_min'):
        GuidanceParams(p_min=0.5, p_max=0.3)


def test_unknown_keys_are_refused() -> None:
    """Unknown sections and keys are named."""
    with pytest.raises(ParameterError, match='robot: wheels'):
        config_from_mapping({'robot': {'wheels': 3}})
    with pytest.raises(ParameterError, match='section'):
        config_from_mapping({'robots': {}})


def test_ros_layout_and_enums(tmp_path: Path) -> None:
    """A ROS 2 parameter file is unwrapped; enum values parse."""
    p = tmp_path / 'p.yaml'
    p.write_text('walker:\n  ros__parameters:\n    mode: passive\n    guidance:\n      index_evaluation: plan\n')
    cfg = load_config(p)
    assert cfg.mode is Mode.PASSIVE
    assert cfg.guidance.index_evaluation is IndexEvaluation.PLAN
    assert cfg.base_dir == tmp_path


def test_bad_files(tmp_path: Path) -> None:
    """Missing, non-YAML and non-mapping files give clear errors."""
    with pytest.raises(ParameterError, match='cannot read'):
        load_config(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('a: [1, 2\n')
    with pytest.raises(ParameterError, match='not valid YAML'):
        load_config(bad)
    lst = tmp_path / 'list.yaml'
    lst.write_text('- 1\n')
    with pytest.raises(ParameterError, match='mapping'):
        load_config(lst)


def test_replace() -> None:
    """Config.replace changes one field."""
    assert Config().replace(mode=Mode.PASSIVE).mode is Mode.PASSIVE
