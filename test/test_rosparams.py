"""Tests of walkassist_ros.rosparams: ROS's own C parser, and why rclpy's Python reader is not used."""

from __future__ import annotations

from pathlib import Path

import pytest

from walkassist_ros.rosparams import node_parameters, parse_file

_FILE = """\
/**:
  ros__parameters:
    guidance:
      step_budget: 1e300
      period: 0.25
/**/mpc_controller:
  ros__parameters:
    guidance:
      period: 0.5
"""


def test_the_c_parser_reads_numbers_and_sections_as_the_node_does(tmp_path: Path) -> None:
    """1e300 is a number and /**/mpc_controller applies to /mpc_controller, later section winning."""
    path = tmp_path / 'p.yaml'
    path.write_text(_FILE, encoding='utf-8')
    values = node_parameters(parse_file(path), 'mpc_controller')
    assert values == {'guidance.step_budget': 1e300, 'guidance.period': 0.5}


def test_rclpys_python_reader_reads_the_same_file_differently(tmp_path: Path) -> None:
    """The reader of rclpy (parameter_dict_from_yaml_file, PyYAML) reads 1e300 as a string, merges shallowly.

    This is why the walker's commands read parameter files with rcl's own parser: the file a
    node accepts with --params-file must mean the same to `walkassist sim` and `replay`.
    """
    from rclpy.parameter import parameter_dict_from_yaml_file, parameter_value_to_python

    def read(text: str, **kwargs: object) -> dict[str, object]:
        path = tmp_path / 'p.yaml'
        path.write_text(text, encoding='utf-8')
        got = parameter_dict_from_yaml_file(str(path), **kwargs)  # type: ignore[arg-type]
        return {k: parameter_value_to_python(v.value) for k, v in got.items()}

    # the later section's guidance mapping replaces the earlier one's whole: step_budget is lost
    assert read(_FILE, use_wildcard=True) == {'guidance.period': 0.5}
    # alone, 1e300 is a string, where the node reads the number
    only_wildcard = _FILE.split('/**/mpc_controller')[0]
    assert read(only_wildcard, use_wildcard=True)['guidance.step_budget'] == '1e300'
    # and a wildcard section name is not matched against the node's name
    with pytest.raises(RuntimeError, match='does not contain parameters for'):
        read(_FILE, use_wildcard=True, target_nodes=['/mpc_controller'])
