"""Shared plumbing of the walker's nodes: parameters, validation, diagnostics, freshness, time, main.

The nodes are thin shells over ``walkassist_ros.control`` / ``walkassist_ros.sim``;
this module holds what every shell needs, so that none of them repeats it.
The API below is stable (other nodes import it):

Parameters
    ``ParamSpec(name, default, description, unit='', low=None, high=None, choices=(), check=None,
    read_only=False)``
        one parameter: typed default (float/int/bool/str/list), description, unit
        (appended to the description as ``[unit]``), an inclusive range (becomes a
        FloatingPointRange / IntegerRange), string choices, and an optional
        ``check(value) -> reason | None``.
    ``declare_parameters(node, specs) -> dict[str, value]``
        declares each with a ParameterDescriptor (YAML overrides win) and returns the values.
    ``install_validator(node, specs, cross_check=None, on_change=None) -> ParameterValidator``
        an ``add_on_set_parameters_callback`` that refuses a bad value with a reason
        (type, range, choices, ``check``, then ``cross_check(all_values) -> reason | None``
        over the proposed full set); the old value stays. ``on_change(changed_values)``
        runs after a successful set (``add_post_set_parameters_callback``).
    ``parameter_values(node, names) -> dict``  current values by name.
    ``config_param_specs(config=None, prefix='') -> list[ParamSpec]``
        the library's :class:`~walkassist_ros.control.params.Config` (robot.*, guidance.*,
        mode, terrain.*) as specs with units and ranges.
    ``config_from_values(values, prefix='') -> Config``  back to a Config (raises ParameterError).
    ``config_cross_check(prefix='')``  a ``cross_check`` that builds the Config and
        returns the library's ParameterError text as the reason.

Diagnostics
    ``Diagnostics(node, hardware_id='', *, period=1.0)``  a DiagnosticArray publisher on /diagnostics,
        as diagnostic_updater publishes: every status carries ``hardware_id`` (default: the node's
        name), and all statuses go out at least once per ``period`` [s, node clock] besides on change.
        ``set(what, level, message, values=None) -> bool`` keeps the status
        ``'<node>: <what>'`` and publishes at once when its level or message changed
        (returns True then; cheap otherwise); ``publish()`` publishes all statuses;
        ``level(what)``, ``message(what)``, ``statuses()``.
        Levels: ``OK, WARN, ERROR, STALE`` (module constants, bytes as in DiagnosticStatus).
    ``make_status(name, level, message, values=None, hardware_id='') -> DiagnosticStatus``.

Input checks (each returns ``None`` when fine, else the reason as a string)
    ``check_finite(what, values)``, ``check_range(what, value, low, high)``,
    ``check_fresh(what, stamp, now, max_age, max_future=FUTURE_TOLERANCE)`` (age of a header
    stamp by the node's clock: a zero stamp, an age above ``max_age`` s or a stamp more than
    ``max_future`` s in the future are refused; the reason names the bound, not the age),
    ``stamp_age(stamp, now) -> float`` s.

Time
    ``to_sec(t) -> float`` (builtin_interfaces/Time, rclpy Time or Duration),
    ``to_time_msg(seconds) -> builtin_interfaces/Time``, ``now_sec(node) -> float``;
    ``yaw_quaternion(theta) -> (x, y, z, w)``, ``quaternion_yaw(x, y, z, w) -> theta`` [rad].

Main
    ``run_node(node_cls, args=None, executor_cls=SingleThreadedExecutor) -> int``
        ``rclpy.init(args)``, spin ``node_cls()`` until Ctrl-C or external shutdown,
        destroy and shut down cleanly. ``spin_nodes(nodes, executor, context)``
        does the same for several nodes already built.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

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
from walkassist_ros.nodes import topics

__all__ = [
    'DIAGNOSTICS_QOS', 'ERROR', 'OK', 'STALE', 'WARN',
    'Diagnostics', 'ParamSpec', 'ParameterValidator',
    'check_finite', 'check_fresh', 'check_range', 'config_cross_check', 'config_from_values',
    'config_param_specs', 'declare_parameters', 'install_validator', 'make_status', 'now_sec',
    'parameter_values', 'quaternion_yaw', 'run_node', 'spin_nodes', 'stamp_age', 'to_sec', 'to_time_msg',
    'yaw_quaternion',
]

OK: bytes = DiagnosticStatus.OK
WARN: bytes = DiagnosticStatus.WARN
ERROR: bytes = DiagnosticStatus.ERROR
STALE: bytes = DiagnosticStatus.STALE
_LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}

#: /diagnostics: reliable, keep the last 10, volatile (as diagnostic_updater does).
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)

# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------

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


# ---------------------------------------------------------------------------------------------
# Diagnostics
# ---------------------------------------------------------------------------------------------

def make_status(name: str, level: bytes, message: str, values: Mapping[str, Any] | None = None,
                hardware_id: str = '') -> DiagnosticStatus:
    """A DiagnosticStatus; values become KeyValue strings (floats with 6 significant digits)."""
    kvs = []
    for key, value in (values or {}).items():
        text = f'{value:.6g}' if isinstance(value, float) else str(value)
        kvs.append(KeyValue(key=str(key), value=text))
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id, values=kvs)


class Diagnostics:
    """The node's statuses on /diagnostics, named ``'<node>: <what>'``, published on change and each period.

    As diagnostic_updater does: each status has a ``hardware_id`` (the one given, else the node's
    name), and a timer on the node's clock publishes all statuses every ``period`` s (1 s,
    diagnostic_updater's default), besides the publications on change, so that a late listener or
    diagnostic_aggregator sees every status within a period and never marks a quiet node stale.
    On simulated time the period is simulated too (deterministic under replay). ``period=None``:
    no timer, for a node whose own timer calls ``publish()`` once a second.

    ``set`` is cheap when nothing changed (no message is built until ``publish``), so a node
    may call it at its sample rate. Messages are meant to be stable (a reason, not a
    measurement: ages and counts go in ``values``), and faults stay readable even when they
    are not: a change of level publishes at once, a change of message at the same level only
    if the last publication is ``min_interval`` [s, wall] old, else it goes out with the next
    ``set`` or ``publish`` after that; such a change is also logged at most once per
    ``log_interval`` [s, wall] per status (level changes are always logged).
    """

    def __init__(self, node: Node, hardware_id: str = '', *, min_interval: float = 0.1,
                 log_interval: float = 5.0, period: float | None = 1.0) -> None:
        """Create the /diagnostics publisher of ``node`` and its ``period`` [s] timer."""
        self._node = node
        self._hardware_id = hardware_id or node.get_name()
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._state: dict[str, tuple[bytes, str, Mapping[str, Any] | None]] = {}
        self._min_interval = min_interval
        self._log_interval = log_interval
        self._last_publish = -math.inf
        self._pending = False
        self._logged: dict[str, float] = {}
        #: Publications made and changes that waited for the rate limit.
        self.published = 0
        self.deferred = 0
        if period is not None:
            if not (math.isfinite(period) and period > 0.0):
                msg = f'diagnostics period must be > 0 s, got {period!r}'
                raise ValueError(msg)
            node.create_timer(period, self.publish)

    @property
    def hardware_id(self) -> str:
        """The hardware_id of every status."""
        return self._hardware_id

    def name(self, what: str) -> str:
        """The status name for ``what``."""
        return f'{self._node.get_name()}: {what}'

    def set(self, what: str, level: bytes, message: str, values: Mapping[str, Any] | None = None) -> bool:
        """Keep the status of ``what``; publish if its level or message changed (rate-limited, see the class)."""
        old = self._state.get(what)
        self._state[what] = (level, message, dict(values) if values else None)
        changed = old is None or old[0] != level or old[1] != message
        now = time.monotonic()
        if changed:
            if old is None or old[0] != level or now - self._last_publish >= self._min_interval:
                self.publish()
            else:
                self._pending = True
                self.deferred += 1
            self._log(what, old, level, message, now)
        elif self._pending and now - self._last_publish >= self._min_interval:
            self.publish()
        return changed

    def _log(self, what: str, old: tuple[bytes, str, Any] | None, level: bytes, message: str, now: float) -> None:
        same_level = old is not None and old[0] == level
        if same_level and now - self._logged.get(what, -math.inf) < self._log_interval:
            return
        if level in (WARN, ERROR):
            self._logged[what] = now
            self._node.get_logger().warning(f'{what}: {_LEVEL_NAMES[level]} {message}')
        elif old is not None and old[0] in (WARN, ERROR, STALE):
            self._logged[what] = now
            self._node.get_logger().info(f'{what}: recovered ({message})')

    def level(self, what: str) -> bytes | None:
        """Current level of ``what`` (None if never set)."""
        state = self._state.get(what)
        return None if state is None else state[0]

    def message(self, what: str) -> str | None:
        """Current message of ``what`` (None if never set)."""
        state = self._state.get(what)
        return None if state is None else state[1]

    def statuses(self) -> list[DiagnosticStatus]:
        """All current statuses as messages."""
        return [make_status(self.name(what), level, message, values, self._hardware_id)
                for what, (level, message, values) in self._state.items()]

    def publish(self) -> None:
        """Publish all statuses in one DiagnosticArray stamped with the node's clock."""
        if not self._state:
            return
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = self.statuses()
        self._pub.publish(msg)
        self._last_publish = time.monotonic()
        self._pending = False
        self.published += 1


# ---------------------------------------------------------------------------------------------
# Input checks and time
# ---------------------------------------------------------------------------------------------

def to_sec(t: TimeMsg | Time | Duration) -> float:
    """Seconds of a builtin_interfaces/Time, an rclpy Time or an rclpy Duration."""
    if type(t) is TimeMsg:
        return float(t.sec) + float(t.nanosec) * 1e-9
    if isinstance(t, Time):
        return t.nanoseconds * 1e-9
    if isinstance(t, Duration):
        return t.nanoseconds * 1e-9
    return float(t.sec) + float(t.nanosec) * 1e-9


def to_time_msg(seconds: float) -> TimeMsg:
    """builtin_interfaces/Time of ``seconds`` (>= 0, finite)."""
    if not (math.isfinite(seconds) and seconds >= 0.0):
        msg = f'time must be finite and >= 0 s, got {seconds!r}'
        raise ValueError(msg)
    ns = int(round(seconds * 1e9))
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by theta [rad] about z."""
    return 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw [rad] of a quaternion (ZYX convention)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def now_sec(node: Node) -> float:
    """The node's clock (sim time if use_sim_time), s.

    Read from the clock's handle (what ``Clock.now()`` reads) without building an rclpy
    Time: this is called several times per 5 ms sample.
    """
    return node.get_clock().handle.get_now().nanoseconds * 1e-9


def stamp_age(stamp: TimeMsg, now: float | Time) -> float:
    """Age of a header stamp at ``now`` (s, or an rclpy Time), s; negative if the stamp is in the future."""
    now_s = to_sec(now) if isinstance(now, Time) else float(now)
    return now_s - to_sec(stamp)


#: How far [s] a stamp may lie ahead of the receiving node's clock (clock skew, a /clock message
#: a tick late on simulated time) before the message is refused as stamped in the future.
FUTURE_TOLERANCE = 0.02


def check_fresh(what: str, stamp: TimeMsg, now: float | Time, max_age: float,
                max_future: float = FUTURE_TOLERANCE) -> str | None:
    """None if the stamp is set, at most ``max_age`` s old and at most ``max_future`` s ahead, else why.

    The reason is stable (it names the bound, not the age: ``stamp_age`` gives that), so that a
    diagnostic built from it does not change with every message.
    """
    if stamp.sec == 0 and stamp.nanosec == 0:
        return f'{what}: message has no stamp'
    age = stamp_age(stamp, now)
    if age > max_age:
        return f'{what}: stale (older than {max_age:.3f} s)'
    if age < -max_future:
        return f'{what}: stamped in the future (more than {max_future:.3f} s ahead)'
    return None


def check_finite(what: str, values: Iterable[float]) -> str | None:
    """None if every value is a finite number, else why."""
    for i, value in enumerate(values):
        if not math.isfinite(value):
            return f'{what}: value {i} is not finite ({value!r})'
    return None


def check_range(what: str, value: float, low: float, high: float) -> str | None:
    """None if ``low <= value <= high`` (and finite), else why."""
    if not math.isfinite(value):
        return f'{what}: not finite ({value!r})'
    if value < low or value > high:
        return f'{what}: {value:.6g} out of range [{low:.6g}, {high:.6g}]'
    return None


# ---------------------------------------------------------------------------------------------
# Main helpers
# ---------------------------------------------------------------------------------------------

def spin_nodes(nodes: Sequence[Node], executor: rclpy.executors.Executor,
               context: rclpy.context.Context | None = None) -> int:
    """Spin ``nodes`` on ``executor`` until Ctrl-C or external shutdown; clean up; return 0.

    A loop of ``spin_once`` with a timeout rather than ``spin()``: rclpy's EventsExecutor holds
    the interpreter lock in ``spin()`` while idle (the CAN nodes' receive threads would never
    run) and does not return on Ctrl-C; the loop works on every executor.
    """
    ctx = context if context is not None else nodes[0].context if nodes else None
    try:
        for node in nodes:
            executor.add_node(node)
        while ctx is None or ctx.ok():
            try:
                executor.spin_once(timeout_sec=0.1)
            except Exception:
                if ctx is not None and not ctx.ok():
                    break  # shut down (Ctrl-C) while taking a message: that is the way out
                raise
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        if context is None:
            rclpy.try_shutdown()
        else:
            rclpy.try_shutdown(context=context)
    return 0


def run_node(node_cls: Callable[..., Node], args: Sequence[str] | None = None,
             executor_cls: Callable[..., rclpy.executors.Executor] = SingleThreadedExecutor) -> int:
    """``main()`` of a node: rclpy.init(args), spin ``node_cls()``, clean shutdown; exit code.

    The node script's error boundary: a bad input (a parameter file rcl cannot parse, a
    parameter the node refuses, an invalid name) is one line on stderr and exit code 2;
    an unexpected error is one line with the hint ``--verbose for the traceback`` (the
    traceback follows when ``--verbose`` is among the arguments before ``--ros-args``),
    exit code 1.
    """
    import re
    import sys
    import traceback

    import rclpy.exceptions
    from rclpy._rclpy_pybind11 import RCLError

    argv = list(sys.argv[1:] if args is None else args)
    verbose = '--verbose' in (argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv)
    name = re.sub(r'(?<!^)(?=[A-Z])', '_', getattr(node_cls, '__name__', 'node')).lower()

    def fail(text: str, code: int) -> int:
        if verbose and code == 1:
            traceback.print_exc()
        text = ' '.join(re.sub(r', at \S+:\d+', '', text).split())
        hint = ' (--verbose for the traceback)' if code == 1 and not verbose else ''
        print(f'{name}: {"error" if code == 2 else "internal error"}: {text}{hint}', file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return code

    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    for i, arg in enumerate(ros_args[:-1]):
        if arg == '--params-file':  # parsed here first: rcl would log a second line about it
            from walkassist_ros.rosparams import parse_file

            try:
                parse_file(ros_args[i + 1])
            except ParameterError as err:
                return fail(f'cannot start: {err}', 2)
    try:
        rclpy.init(args=None if args is None else list(args))
    except RCLError as err:
        return fail(f'cannot start: {err}', 2)
    try:
        node = node_cls()
    except (ParameterError, rclpy.exceptions.ParameterException, rclpy.exceptions.InvalidParameterException,
            rclpy.exceptions.InvalidParameterTypeException, rclpy.exceptions.InvalidParameterValueException,
            rclpy.exceptions.NameValidationException) as err:
        return fail(f'cannot start: {err}', 2)
    except Exception as err:  # noqa: BLE001 - the boundary
        return fail(f'cannot start: {type(err).__name__}: {err}', 1)
    try:
        return spin_nodes([node], executor_cls())
    except Exception as err:  # noqa: BLE001 - the boundary
        return fail(f'{type(err).__name__}: {err}', 1)
