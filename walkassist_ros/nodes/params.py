"""Node parameters: typed specs with descriptors, declaration and validation, the library Config as parameters."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import (
    BOUNDS,
    Config,
    GuidanceParams,
    IndexEvaluation,
    LoadParams,
    Mode,
    ProgressParams,
    RobotParams,
    config_from_mapping,
)

__all__ = ['ParamSpec', 'ParameterValidator', 'config_cross_check', 'config_from_values', 'config_param_specs',
           'declare_parameters', 'install_validator', 'parameter_values']

_PTYPE = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: name, typed default, description with unit, range, choices, check."""

    #: Dotted parameter name, e.g. ``guidance.period``.
    name: str
    #: Typed default (its type is the parameter's type: float, int, bool, str, list of float/str).
    default: Any
    #: What the parameter means.
    description: str
    #: SI unit, appended to the description as ``[unit]`` ('' for dimensionless).
    unit: str = ''
    #: Inclusive lower bound (numbers), or None.
    low: float | None = None
    #: Inclusive upper bound (numbers), or None.
    high: float | None = None
    #: Allowed values of a string parameter (empty: any).
    choices: tuple[str, ...] = ()
    #: Extra check ``check(value) -> reason | None``.
    check: Callable[[Any], str | None] | None = None
    #: Refuse changes at run time.
    read_only: bool = False

    def ptype(self) -> int:
        """The rcl_interfaces ParameterType of the default."""
        if isinstance(self.default, (list, tuple)):
            if all(isinstance(v, str) for v in self.default) and self.default:
                return ParameterType.PARAMETER_STRING_ARRAY
            if all(isinstance(v, int) and not isinstance(v, bool) for v in self.default) and self.default:
                return ParameterType.PARAMETER_INTEGER_ARRAY
            return ParameterType.PARAMETER_DOUBLE_ARRAY
        return _PTYPE[type(self.default)]

    def descriptor(self) -> ParameterDescriptor:
        """A ParameterDescriptor with the description, unit, range and choices."""
        text = self.description
        if self.unit:
            text = f'{text} [{self.unit}]'
        if self.choices:
            text = f'{text} (one of: {", ".join(self.choices)})'
        desc = ParameterDescriptor(name=self.name, type=self.ptype(), description=text, read_only=self.read_only)
        if self.low is not None or self.high is not None:
            low = -math.inf if self.low is None else self.low
            high = math.inf if self.high is None else self.high
            if desc.type == ParameterType.PARAMETER_DOUBLE:
                # rcl_interfaces ranges need finite ends; +-1e300 stands for unbounded.
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(max(low, -1e300)), to_value=float(min(high, 1e300)), step=0.0)]
            elif desc.type == ParameterType.PARAMETER_INTEGER:
                desc.integer_range = [IntegerRange(
                    from_value=int(max(low, -2**62)), to_value=int(min(high, 2**62)), step=0)]
        if desc.type == ParameterType.PARAMETER_DOUBLE_ARRAY:
            desc.dynamic_typing = False
        return desc

    def validate(self, value: Any) -> str | None:
        """Reason why ``value`` is refused, or None."""
        if self.ptype() == ParameterType.PARAMETER_DOUBLE:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f'{self.name} must be a number, got {value!r}'
            if not math.isfinite(value):
                return f'{self.name} must be finite, got {value!r}'
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if self.low is not None and value < self.low:
                return f'{self.name} must be >= {self.low} {self.unit}'.rstrip() + f', got {value!r}'
            if self.high is not None and value > self.high:
                return f'{self.name} must be <= {self.high} {self.unit}'.rstrip() + f', got {value!r}'
        if self.choices and value not in self.choices:
            return f'{self.name} must be one of {", ".join(self.choices)}, got {value!r}'
        if self.check is not None:
            return self.check(value)
        return None


def _plain(value: Any) -> Any:
    """Parameter value as plain Python (arrays to lists)."""
    if hasattr(value, 'tolist'):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


def declare_parameters(node: Node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare each spec on ``node`` with its descriptor; return the values (overrides applied).

    A value from a parameter file that the spec refuses raises ParameterError
    naming the parameter, so a bad YAML file stops the node at start.
    """
    values: dict[str, Any] = {}
    for spec in specs:
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        try:
            param = node.declare_parameter(spec.name, default, spec.descriptor())
        except Exception as err:  # rclpy raises several exception types here
            msg = f'parameter {spec.name}: {err}'
            raise ParameterError(msg) from err
        value = _plain(param.value)
        reason = spec.validate(value)
        if reason is not None:
            msg = f'parameter {spec.name}: {reason}'
            raise ParameterError(msg)
        values[spec.name] = value
    return values


def parameter_values(node: Node, names: Iterable[str]) -> dict[str, Any]:
    """Current values of the named parameters, as plain Python."""
    return {name: _plain(node.get_parameter(name).value) for name in names}


class ParameterValidator:
    """Validates run-time parameter changes against specs; refused changes leave the old values."""

    def __init__(self, node: Node, specs: Iterable[ParamSpec],
                 cross_check: Callable[[dict[str, Any]], str | None] | None = None,
                 on_change: Callable[[dict[str, Any]], None] | None = None) -> None:
        """Register the callbacks on ``node`` (after the specs are declared)."""
        self._node = node
        self._specs = {s.name: s for s in specs}
        self._cross_check = cross_check
        self._on_change = on_change
        #: Reason of the last refusal ('' if none yet), for tests and diagnostics.
        self.last_refusal = ''
        node.add_on_set_parameters_callback(self._validate)
        if on_change is not None:
            node.add_post_set_parameters_callback(self._changed)

    def _validate(self, params: list[rclpy.parameter.Parameter]) -> SetParametersResult:
        proposed = parameter_values(self._node, self._specs)
        for param in params:
            spec = self._specs.get(param.name)
            value = _plain(param.value)
            if spec is not None:
                if spec.ptype() == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) \
                        and not isinstance(value, bool):
                    value = float(value)
                reason = spec.validate(value)
                if reason is not None:
                    return self._refuse(reason)
            proposed[param.name] = value
        if self._cross_check is not None:
            reason = self._cross_check(proposed)
            if reason is not None:
                return self._refuse(reason)
        return SetParametersResult(successful=True)

    def _refuse(self, reason: str) -> SetParametersResult:
        self.last_refusal = reason
        self._node.get_logger().warning(f'parameter change refused: {reason}')
        return SetParametersResult(successful=False, reason=reason)

    def _changed(self, params: list[rclpy.parameter.Parameter]) -> None:
        assert self._on_change is not None
        self._on_change({p.name: _plain(p.value) for p in params})


def install_validator(node: Node, specs: Iterable[ParamSpec],
                      cross_check: Callable[[dict[str, Any]], str | None] | None = None,
                      on_change: Callable[[dict[str, Any]], None] | None = None) -> ParameterValidator:
    """Refuse bad run-time values with a reason (see :class:`ParameterValidator`)."""
    return ParameterValidator(node, specs, cross_check=cross_check, on_change=on_change)


# Descriptions of the library's Config fields (params.py is the source of the values, of their
# units and bounds, BOUNDS, and of the full validation; these make the descriptors informative).
_ROBOT_META: dict[str, str] = {
    'mass': 'mass m of the walker (and the part of the user it carries)',
    'inertia_11': 'body inertia I11 about the forward axis',
    'inertia_22': 'body inertia I22 about the lateral axis',
    'inertia_33': 'body inertia I33 about the vertical axis',
    'inertia_13': 'product of inertia I13',
    'wheel_radius': 'wheel radius r',
    'half_track': 'half the distance b between the wheels',
    'gravity': 'gravitational acceleration g',
}


_GUIDANCE_META: dict[str, str] = {
    'period': 'MPC period dt (the guidance step runs every period on the node clock)',
    'v_bar': 'desired walking speed v_bar',
    'omega_bar': 'desired turning speed omega_bar',
    'force_tol': 'handle force below which K = 0 (user not pushing)',
    'v_tol': 'speed below which K = 0 (start from rest)',
    'p_min': 'minimum passive index p_min, eq. (29)',
    'p_max': 'maximum passive index p_max, eq. (29)',
    'beta': 'speed-increase margin beta in (0.5, 1)',
    'rho_d': 'deceleration factor rho_d in [0.5, 1)',
    'rho_i': 'acceleration factor rho_i in (1, 2]',
    'gamma': 'time constant gamma of the speed scaling, eq. (26)',
    'max_iterations': 'bound on n in the gain-selection loops (rho_i^n <= 1e6, rho_d^n >= 1e-6)',
    'turn_radius': 'radius c of the planner tangent circles',
    'max_arc_angle': 'largest arc angle theta_m before an arc is split',
    'index_evaluation': 'where p, v, omega are evaluated in the gain loops',
    'period_samples': 'samples of a control period for p, v, omega, K',
    'cost_samples': 'samples of the plan for the integral of eq. (24)',
    'tf_search': 't_f search interval as multiples of distance / speed (each in [0.01, 100])',
    'tf_candidates': 't_f candidates per search pass',
    'waypoint_tolerance': 'distance to the waypoint normal line counted as reached',
    'waypoint_turn_rate': "turn rate planned at a waypoint: 'zero' (Section IV-B) or 'path' (v / c on an arc)",
    'standstill_speed': 'speed below which the holding brake may engage',
    'release_gain': 'brake gain when released, at the goal or on invalid input',
    'hold_gain': 'holding-brake gain while it engages',
    'torque_limit': 'largest torque per wheel (brake and motor)',
    'goal_deceleration': 'deceleration of the braking to a standstill at the goal (then the holding brake)',
    'max_route_length': 'longest route planned or followed, and farthest a waypoint may be from the walker',
    'step_budget': 'longest computation of a guidance step (at most the period); past it the step brakes',
}


_PROGRESS_META: dict[str, str] = {
    'min_advance': 'progress monitor: the distance to go must fall by this much to count as progress',
    'stall_warn': 'progress monitor: pushed time without progress that warns',
    'stall_error': 'progress monitor: pushed time without progress that is an ERROR (stop and hold)',
    'regress_warn': 'progress monitor: distance to go above its smallest value that warns (moving away)',
    'regress_error': 'progress monitor: distance to go above its smallest value that is an ERROR',
    'off_path_warn': 'progress monitor: cross-track error that warns and re-plans from the current pose',
    'off_path_error': 'progress monitor: cross-track error that is an ERROR',
    'max_replans': 'progress monitor: re-plans from the current pose per route',
    'max_restarts': 'progress monitor: starts from GUIDE within restart_window that warn when exceeded',
    'restart_window': 'progress monitor: window of pushed time over which starts are counted',
    'arrival_slip': 'progress monitor: planned arrival later than the earliest by this much is late',
    'arrival_time': 'progress monitor: pushed time for which a late arrival warns',
    'on_error': "progress monitor's action at ERROR: 'stop' (brake, hold until a new route or pose) or 'report'",
}


_LOAD_META: dict[str, str] = {
    'enabled': "estimate the walker's effective mass online (docs/load.md); false: robot.mass throughout",
    'max_payload': 'largest mass beyond robot.mass the load estimate may reach',
    'min_mass': 'smallest mass the load estimate may reach (above robot.mass: robot.mass)',
    'window': 'integration window of the load estimate, eq. (L2): one update per window',
    'memory': 'forgetting time constant of the load estimate, lambda = exp(-window / memory), eq. (L4)',
    'min_excitation': 'smallest mean forward specific force over a window that updates the load estimate',
    'min_speed': 'slowest speed at which a sample counts for the load estimate',
    'noise': 'standard deviation of the window-mean force residual of eq. (L3)',
    'prior_stddev': 'standard deviation of the prior robot.mass (the initial P of eq. (L4) is its square)',
    'deadband': 'load estimates within this of robot.mass use robot.mass itself, eq. (L6)',
    'max_gap': 'longest interval between two samples of a window (longer: the window restarts)',
    'reset_residual': 'residuals beyond this many load.noise in two windows in a row reset P (the load changed)',
}


_TERRAIN_META: dict[str, tuple[Any, str]] = {
    'kind': ('sigmoid', 'terrain kind'),
    'height': (0.3, 'sigmoid slope height'),
    'steepness': (2.0, 'sigmoid steepness'),
    'center': (3.0, 'sigmoid centre along y'),
    'file': ('', "CSV of surveyed y,z points for kind 'table' (relative to the config directory)"),
}


_TERRAIN_KINDS = ('sigmoid', 'flat', 'table')


def _bounds(name: str, integer: bool) -> tuple[str, float | None, float | None]:
    """Unit and inclusive (low, high) of a Config parameter from the library's BOUNDS (None: not numeric)."""
    bound = BOUNDS.get(name)
    if bound is None:
        return '', None, None
    if integer:
        return bound.unit, int(math.ceil(bound.low)), int(math.floor(bound.high))
    return bound.unit, bound.low, bound.high


def _dataclass_specs(section: str, obj: Any, meta: Mapping[str, str], prefix: str) -> list[ParamSpec]:
    specs = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        text = meta.get(f.name, f'{section}.{f.name} (see walkassist_ros/control/params.py)')
        choices: tuple[str, ...] = ()
        if isinstance(value, IndexEvaluation):
            value, choices = value.value, tuple(m.value for m in IndexEvaluation)
        elif f.name == 'waypoint_turn_rate':
            choices = ('zero', 'path')
        elif f.name == 'on_error':
            choices = ('stop', 'report')
        integer = isinstance(value, int) and not isinstance(value, bool)
        unit, low, high = _bounds(f'{section}.{f.name}', integer)
        if isinstance(value, tuple):
            value = [float(v) for v in value]
            low = high = None  # an array: its ends are checked by the library (config_cross_check)
        specs.append(ParamSpec(f'{prefix}{section}.{f.name}', value, text, unit, low, high, choices))
    return specs


def config_param_specs(config: Config | None = None, prefix: str = '') -> list[ParamSpec]:
    """The library Config as parameter specs: ``robot.*``, ``guidance.*``, ``progress.*``, ``mode``, ``terrain.*``.

    Defaults come from ``config`` (default: the library defaults, i.e. Section VII);
    a parameter file overrides them. Every number has the library's finite bounds
    (:data:`walkassist_ros.control.params.BOUNDS`) as its inclusive range; the full
    validation (open ends, e.g. beta in (0.5, 1), and relations such as p_min <= p_max or
    step_budget <= period) is the library's, via :func:`config_cross_check`.
    """
    config = config or Config()
    specs = _dataclass_specs('robot', config.robot, _ROBOT_META, prefix)
    specs += _dataclass_specs('guidance', config.guidance, _GUIDANCE_META, prefix)
    specs += _dataclass_specs('progress', config.progress, _PROGRESS_META, prefix)
    specs += _dataclass_specs('load', config.load, _LOAD_META, prefix)
    specs.append(ParamSpec(f'{prefix}mode', config.mode.value,
                           'active: brakes + gravity compensation; passive: brakes only', '',
                           choices=tuple(m.value for m in Mode)))
    terrain = dict(config.terrain)
    for key, (default, text) in _TERRAIN_META.items():
        value = terrain.get(key, default)
        if key == 'file' and config.base_dir is not None and value and not Path(value).is_absolute():
            value = str(Path(config.base_dir) / value)
        unit, low, high = _bounds(f'terrain.{key}', False)
        if isinstance(default, float):
            value = float(value)
        specs.append(ParamSpec(f'{prefix}terrain.{key}', value, text, unit, low, high,
                               choices=_TERRAIN_KINDS if key == 'kind' else ()))
    return specs


def config_from_values(values: Mapping[str, Any], prefix: str = '') -> Config:
    """Build the library Config from parameter values named as :func:`config_param_specs` names them.

    Raises :class:`~walkassist_ros.control.errors.ParameterError` (the library's message).
    """
    robot_names = {f.name for f in dataclasses.fields(RobotParams)}
    guidance_names = {f.name for f in dataclasses.fields(GuidanceParams)}
    progress_names = {f.name for f in dataclasses.fields(ProgressParams)}
    load_names = {f.name for f in dataclasses.fields(LoadParams)}
    data: dict[str, Any] = {'robot': {}, 'guidance': {}, 'terrain': {}, 'progress': {}, 'load': {}}
    for name, value in values.items():
        if not name.startswith(prefix):
            continue
        key = name[len(prefix):]
        section, _, sub = key.partition('.')
        if section == 'robot' and sub in robot_names:
            data['robot'][sub] = value
        elif section == 'guidance' and sub in guidance_names:
            data['guidance'][sub] = value
        elif section == 'progress' and sub in progress_names:
            data['progress'][sub] = value
        elif section == 'load' and sub in load_names:
            data['load'][sub] = value
        elif key == 'mode':
            data['mode'] = value
        elif section == 'terrain' and sub in _TERRAIN_META:
            data['terrain'][sub] = value
    terrain = data['terrain']
    kind = terrain.get('kind', 'sigmoid')
    if kind == 'flat':
        data['terrain'] = {'kind': 'flat'}
    elif kind == 'table':
        data['terrain'] = {'kind': 'table', 'file': terrain.get('file', '')}
    else:
        data['terrain'] = {k: v for k, v in terrain.items() if k != 'file'}
    config = config_from_mapping(data)
    from walkassist_ros.control.terrain import terrain_from_config
    terrain_from_config(config.terrain)  # validate the terrain description too
    return config


def config_cross_check(prefix: str = '') -> Callable[[dict[str, Any]], str | None]:
    """A ``cross_check`` for :func:`install_validator`: the library's ParameterError text, or None."""
    def check(values: dict[str, Any]) -> str | None:
        try:
            config_from_values(values, prefix)
        except ParameterError as err:
            return str(err)
        except (OSError, ValueError) as err:
            return f'invalid configuration: {err}'
        return None
    return check
