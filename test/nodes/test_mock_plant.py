"""mock_hardware takes the plant's robot, terrain and user from the same file as ``walkassist sim --plant-params``."""

from __future__ import annotations

from pathlib import Path

import pytest
import rclpy
from rclpy.parameter import Parameter

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.mock_hardware import MockHardware
from walkassist_ros.session.paramfiles import known_names

REPO = Path(__file__).resolve().parents[2]


def _mock(ctx: rclpy.context.Context, *args: str, **params: object) -> MockHardware:
    return MockHardware(context=ctx, cli_args=list(args), parameter_overrides=[
        Parameter(k.replace('__', '.'), value=v) for k, v in params.items()] + [Parameter('autostart', value=False)])


def test_the_plant_file_sets_the_mock_plant_apart_from_the_model() -> None:
    """--params-file config/plant_heavy.yaml: the mock's plant weighs 39 kg, its model (robot.mass) 30 kg."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        m = _mock(ctx, '--ros-args', '--params-file', str(REPO / 'config' / 'plant_heavy.yaml'))
        try:
            assert m.plant.robot.mass == 39.0 and m.walker.config.robot.mass == 30.0
            assert m.get_parameter('plant.robot.mass').value == 39.0
            assert m.walker.user.mean == 10.0
        finally:
            m.destroy_node()
        m = _mock(ctx, plant__terrain__kind='flat', plant__robot__wheel_radius=0.0635)
        try:
            assert m.plant.terrain.eval_scalar(3.0)[1] == 0.0 and m.plant.robot.wheel_radius == 0.0635
        finally:
            m.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


@pytest.mark.parametrize(('name', 'value', 'words'), [
    ('plant.robot.mass', 0.5, 'plant.robot.mass must be 0'),
    ('plant.terrain.kind', 'table', 'plant.terrain.file must name a CSV'),
])
def test_a_bad_plant_value_is_refused_by_name(name: str, value: object, words: str) -> None:
    """Out of the robot's bounds, a table without its file: the mock refuses to start, naming the parameter."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ParameterError, match=words):
            _mock(ctx, **{name.replace('.', '__'): value})
    finally:
        rclpy.shutdown(context=ctx)


def test_the_plant_parameters_are_mock_parameters() -> None:
    """The names a plant file may hold are the mock's (the parameter-file check knows them)."""
    names = known_names('mock_hardware')
    for name in ('plant.robot.mass', 'plant.robot.half_track', 'plant.terrain.kind', 'plant.half_track_scale',
                 'user.mean', 'user.release_after'):
        assert name in names
