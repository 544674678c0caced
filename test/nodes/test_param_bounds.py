"""Every numeric parameter of every node has finite bounds holding its default (issue 9, point 3)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest

rclpy = pytest.importorskip('rclpy')

from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from walkassist_ros.control.errors import ParameterError  # noqa: E402
from walkassist_ros.nodes import (  # noqa: E402
    force_sensor,
    governor,
    mock_hardware,
    mpc_controller,
    planner,
    recorder,
    slope_sensor,
    wheel_drives,
)
from walkassist_ros.nodes.params import ParamSpec, config_param_specs  # noqa: E402

#: Each node's parameter specs, by the module that owns them (bringup and sensor_base declare none
#: of their own: the sensor nodes' lists are force_sensor's and slope_sensor's, bus.* included).
SPECS: dict[str, list[ParamSpec]] = {
    'common.config_param_specs': config_param_specs(),
    'planner': list(planner.NODE_SPECS),
    'mpc_controller': list(mpc_controller.NODE_SPECS),
    'mock_hardware': mock_hardware.mock_param_specs(),
    'wheel_drives': wheel_drives._specs(),
    'governor': [*governor.GOVERNOR_SPECS, *governor.GOVERNOR_ROBOT_SPECS],
    'recorder': recorder._specs(),
    'force_sensor': force_sensor._specs(),
    'slope_sensor': slope_sensor._specs(),
}

#: Parameters without finite bounds in files other sessions own (reported to the lead, not edited here).
#: strict: the marker fails once its owner adds the bounds, so that it is removed then.
KNOWN_UNBOUNDED: set[tuple[str, str]] = set()

_NUMERIC = (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE)


def _numeric_specs() -> Iterator[object]:
    for owner, specs in SPECS.items():
        for spec in specs:
            if spec.ptype() in _NUMERIC:
                marks = [pytest.mark.xfail(strict=True, reason=f'{owner} owns it')] \
                    if (owner, spec.name) in KNOWN_UNBOUNDED else []
                yield pytest.param(spec, id=f'{owner}:{spec.name}', marks=marks)


@pytest.mark.parametrize('spec', list(_numeric_specs()))
def test_numeric_parameter_has_finite_bounds_around_its_default(spec: ParamSpec) -> None:
    """``low`` and ``high`` are set and finite, the default lies within, and the descriptor carries them."""
    assert spec.low is not None and spec.high is not None, f'{spec.name} has no bounds'
    assert math.isfinite(spec.low) and math.isfinite(spec.high) and spec.low < spec.high
    assert spec.low <= spec.default <= spec.high
    d = spec.descriptor()
    rng = d.floating_point_range if d.type == ParameterType.PARAMETER_DOUBLE else d.integer_range
    assert (rng[0].from_value, rng[0].to_value) == (spec.low, spec.high)
    assert spec.validate(spec.high * 2 + 1) is not None and spec.validate(spec.low - abs(spec.low) - 1) is not None


def test_every_module_has_numeric_parameters_listed() -> None:
    """The spec lists are not empty (a renamed function would silently test nothing)."""
    assert all(any(s.ptype() in _NUMERIC for s in specs) for specs in SPECS.values())


@pytest.fixture
def ctx() -> Iterator[rclpy.context.Context]:
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.shutdown(context=context)


def test_ros2_param_set_refuses_the_freezing_value(ctx: rclpy.context.Context) -> None:
    """`ros2 param set guidance.tf_candidates 100000000` is refused with the bound as the reason."""
    node = planner.Planner(context=ctx)
    try:
        d = node.describe_parameter('guidance.tf_candidates')
        assert (d.integer_range[0].from_value, d.integer_range[0].to_value) == (8, 200)
        r = node.set_parameters([Parameter('guidance.tf_candidates', value=100_000_000)])[0]
        assert not r.successful and 'guidance.tf_candidates' in r.reason and '200' in r.reason
        assert node.get_parameter('guidance.tf_candidates').value == 24
        r = node.set_parameters([Parameter('guidance.period', value=20.0)])[0]
        assert not r.successful and 'guidance.period' in r.reason
        r = node.set_parameters([Parameter('guidance.step_budget', value=0.2)])[0]
        assert r.successful  # <= period 0.25 s
        r = node.set_parameters([Parameter('guidance.period', value=0.1)])[0]
        assert r.successful  # the step's budget is then the period
    finally:
        node.destroy_node()


def test_a_parameter_file_beyond_a_bound_stops_the_node(ctx: rclpy.context.Context) -> None:
    """An override beyond a bound (as from a parameter file) refuses to start the node, naming it."""
    with pytest.raises(ParameterError, match='guidance.max_iterations'):
        planner.Planner(context=ctx, parameter_overrides=[Parameter('guidance.max_iterations', value=10**6)])


def test_the_controller_refuses_the_freezing_value(ctx: rclpy.context.Context) -> None:
    """The reported case: mpc_controller refuses guidance.tf_candidates = 1e8 and keeps guiding with 24."""
    node = mpc_controller.MpcController(context=ctx)
    try:
        r = node.set_parameters([Parameter('guidance.tf_candidates', value=100_000_000)])[0]
        assert not r.successful and 'guidance.tf_candidates' in r.reason
        assert node.guidance.params.tf_candidates == 24
        r = node.set_parameters([Parameter('guidance.max_iterations', value=10**6)])[0]
        assert not r.successful and 'guidance.max_iterations' in r.reason
    finally:
        node.destroy_node()
