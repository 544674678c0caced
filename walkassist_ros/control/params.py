"""Parameters of the walker and of its guidance, in SI units, with validation.

The defaults are the values of the paper's Section VII. Everything the paper
leaves open is a parameter here too; its default and the reason for it are
written beside the field.

The YAML file ``config/walkassist.yaml`` holds the same values in the ROS 2
parameter-file layout (``/**: ros__parameters: robot: mass: ...``), so that the
nodes and the library read one file. :func:`load_config` reads it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from walkassist_ros.control.errors import ParameterError

__all__ = [
    'Config',
    'GuidanceParams',
    'IndexEvaluation',
    'Mode',
    'RobotParams',
    'config_from_mapping',
    'load_config',
    'DEFAULT_CONFIG',
]


def _default_config() -> Path:
    """The package's parameter file: the source tree's, else the installed share/ directory's."""
    here = Path(__file__).resolve().parents[2] / 'config' / 'walkassist.yaml'
    if here.is_file():
        return here
    prefixes = [sys.prefix, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)]
    for prefix in prefixes:
        candidate = Path(prefix) / 'share' / 'walkassist_ros' / 'config' / 'walkassist.yaml'
        if prefix and candidate.is_file():
            return candidate
    return here


#: The package's parameter file (source tree or installed share/ directory).
DEFAULT_CONFIG = _default_config()


class Mode(str, Enum):
    """Control mode: brakes only, or brakes plus gravity compensation."""

    #: Brakes only (passive): tau = -K * wheel speed, eq. (13) without its gravity term.
    PASSIVE = 'passive'
    #: Brakes plus gravity compensation: law (13) as printed.
    ACTIVE = 'active'


class IndexEvaluation(str, Enum):
    """Where the passive index p, v and omega of the brake-gain algorithm are evaluated."""

    #: At the start of the plan only (t = 0).
    START = 'start'
    #: Over the coming control period [0, dt]: the worst sample counts.
    PERIOD = 'period'
    #: Over the whole plan to the current waypoint [0, t_f]: the worst sample counts.
    PLAN = 'plan'


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        msg = f'{name} must be a positive finite number, got {value!r}'
        raise ParameterError(msg)


def _check_nonnegative(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        msg = f'{name} must be a non-negative finite number, got {value!r}'
        raise ParameterError(msg)


def _check_finite(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        msg = f'{name} must be a finite number, got {value!r}'
        raise ParameterError(msg)


@dataclass(frozen=True, slots=True)
class RobotParams:
    """Mass properties and geometry of the walker (Section II, values of Section VII)."""

    #: Mass m of walker (and the part of the user it carries), kg.
    mass: float = 30.0
    #: Body inertia I11 about the forward axis, kg m^2.
    inertia_11: float = 2.61
    #: Body inertia I22 about the lateral axis, kg m^2.
    inertia_22: float = 2.61
    #: Body inertia I33 about the vertical axis, kg m^2.
    inertia_33: float = 5.22
    #: Product of inertia I13, kg m^2.
    inertia_13: float = 1.74
    #: Wheel radius r, m.
    wheel_radius: float = 0.0605
    #: Half the distance b between the two wheels, m.
    half_track: float = 0.295
    #: Gravitational acceleration g, m/s^2.
    gravity: float = 9.81

    def __post_init__(self) -> None:
        """Validate every field."""
        for name in ('mass', 'inertia_11', 'inertia_22', 'inertia_33', 'wheel_radius', 'half_track', 'gravity'):
            _check_positive(f'robot.{name}', getattr(self, name))
        _check_finite('robot.inertia_13', self.inertia_13)


@dataclass(frozen=True, slots=True)
class GuidanceParams:
    """Parameters of the brake-gain algorithm (Section V) and the MPC (Section VI)."""

    #: MPC period dt, s (Section VII: 0.25 s).
    period: float = 0.25
    #: Desired walking speed v_bar, m/s.
    v_bar: float = 0.3
    #: Desired turning speed omega_bar, rad/s.
    omega_bar: float = 0.3
    #: Force below which K = 0 (the user is not pushing), N.
    force_tol: float = 0.1
    #: Speed below which K = 0 (start from rest, and the eq. (20) singularity), m/s.
    v_tol: float = 0.03
    #: Minimum passive index p_min (eq. 29), dimensionless.
    p_min: float = 0.1
    #: Maximum passive index p_max (eq. 29), dimensionless.
    p_max: float = 0.3
    #: Speed-increase margin beta in (0.5, 1), dimensionless.
    beta: float = 0.95
    #: Deceleration factor rho_d in (0, 1): a = rho_d^n, dimensionless.
    rho_d: float = 0.98
    #: Acceleration factor rho_i > 1: a = rho_i^n, dimensionless.
    rho_i: float = 1.02
    #: Time constant gamma of the speed scaling (eq. 26), s. Not in the paper;
    #: 1 s lets a speed change settle within a few periods.
    gamma: float = 1.0
    #: Bound on n in the gain-selection loops (the paper's loops are unbounded);
    #: 200 allows a = 1.02^200 = 52 and 0.98^200 = 0.018.
    max_iterations: int = 200
    #: Radius c of the static planner's tangent circles, m. Not in the paper; the
    #: S-shaped run's 0.139 rad/s at about 0.3 m/s means arcs of about 2 m.
    turn_radius: float = 2.0
    #: Largest arc angle theta_m before an arc is split, rad. Not in the paper;
    #: pi/2 gives the paper's waypoint counts (2 and 4 before the goal).
    max_arc_angle: float = math.pi / 2
    #: Where p, v, omega are evaluated in the gain-selection loops. Not in the
    #: paper; over the coming period, since the gains are applied there.
    index_evaluation: IndexEvaluation = IndexEvaluation.PERIOD
    #: Samples of a control period at which the plan is evaluated (p, v, omega, K).
    period_samples: int = 26
    #: Samples of the plan used for the integral of eq. (24).
    cost_samples: int = 16
    #: Candidate final times t_f, as multiples of distance / speed, searched for eq. (24).
    tf_search: tuple[float, float] = (0.6, 3.0)
    #: Number of t_f candidates of the search for eq. (24) (a geometric grid).
    tf_candidates: int = 24
    #: A waypoint is reached when the walker is within this distance of the line
    #: through it normal to its heading (or past it), m. Not in the paper.
    waypoint_tolerance: float = 0.01
    #: The turn rate planned at a waypoint: 'zero' as Section IV-B says
    #: (omega(t_f) = 0), or 'path': v times the curvature of the static path's
    #: segment that ends there (v/c at the end of an arc, 0 after a line).
    waypoint_turn_rate: str = 'zero'
    #: Speed below which the walker counts as standing, for the holding brake, m/s.
    standstill_speed: float = 0.005
    #: Brake gain used to stop the walker when the handles are released, the goal
    #: is reached or the input is invalid, N m s/rad. Not in the paper (its K = 0
    #: there would let the walker roll); 0.12 stops it within about a second.
    release_gain: float = 0.12
    #: Brake gain of the holding brake while it engages, N m s/rad.
    hold_gain: float = 2.0
    #: Largest torque a wheel drive may apply, N m (each wheel, brake and motor).
    torque_limit: float = 10.0
    #: Deceleration with which the walker brakes to a standstill at the goal, m/s^2. Not in the
    #: paper (it ends at the goal); 0.5 m/s^2 stops a walker at 0.3 m/s in about a second and a
    #: half without a jolt, against the user's push; then the holding brake holds until a new goal.
    goal_deceleration: float = 0.5

    def __post_init__(self) -> None:
        """Validate every field."""
        for name in ('period', 'v_bar', 'omega_bar', 'v_tol', 'gamma', 'turn_radius', 'waypoint_tolerance'):
            _check_positive(f'guidance.{name}', getattr(self, name))
        for name in ('release_gain', 'hold_gain', 'torque_limit', 'goal_deceleration'):
            _check_positive(f'guidance.{name}', getattr(self, name))
        for name in ('force_tol', 'p_min', 'p_max', 'standstill_speed'):
            _check_nonnegative(f'guidance.{name}', getattr(self, name))
        if self.p_min > self.p_max:
            msg = f'guidance.p_min ({self.p_min}) must not exceed guidance.p_max ({self.p_max})'
            raise ParameterError(msg)
        if not 0.5 < self.beta < 1.0:
            msg = f'guidance.beta must lie in (0.5, 1), got {self.beta!r}'
            raise ParameterError(msg)
        if not 0.0 < self.rho_d < 1.0:
            msg = f'guidance.rho_d must lie in (0, 1), got {self.rho_d!r}'
            raise ParameterError(msg)
        if not (math.isfinite(self.rho_i) and self.rho_i > 1.0):
            msg = f'guidance.rho_i must be greater than 1, got {self.rho_i!r}'
            raise ParameterError(msg)
        if not 0.0 < self.max_arc_angle <= 2 * math.pi:
            msg = f'guidance.max_arc_angle must lie in (0, 2 pi] rad, got {self.max_arc_angle!r}'
            raise ParameterError(msg)
        for name, low in (('max_iterations', 1), ('period_samples', 3), ('cost_samples', 8), ('tf_candidates', 8)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                msg = f'guidance.{name} must be an integer >= {low}, got {value!r}'
                raise ParameterError(msg)
        lo, hi = self.tf_search
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            msg = f'guidance.tf_search must be (low, high) with 0 < low < high, got {self.tf_search!r}'
            raise ParameterError(msg)
        if self.waypoint_turn_rate not in ('zero', 'path'):
            msg = f"guidance.waypoint_turn_rate must be 'zero' or 'path', got {self.waypoint_turn_rate!r}"
            raise ParameterError(msg)
        if not isinstance(self.index_evaluation, IndexEvaluation):
            object.__setattr__(self, 'index_evaluation', _enum(IndexEvaluation, 'guidance.index_evaluation',
                                                               self.index_evaluation))


def _enum(cls: type[Enum], name: str, value: object) -> Any:
    try:
        return cls(value)
    except ValueError:
        choices = ', '.join(repr(m.value) for m in cls)  # type: ignore[attr-defined]
        msg = f'{name} must be one of {choices}, got {value!r}'
        raise ParameterError(msg) from None


@dataclass(frozen=True, slots=True)
class Config:
    """Everything the guidance needs: robot, algorithm, mode and terrain description."""

    robot: RobotParams = field(default_factory=RobotParams)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    mode: Mode = Mode.ACTIVE
    #: Terrain description for :func:`walkassist_ros.control.terrain.terrain_from_config`.
    terrain: Mapping[str, Any] = field(
        default_factory=lambda: {'kind': 'sigmoid', 'height': 0.3, 'steepness': 2.0, 'center': 3.0})
    #: Directory that relative file names in the terrain description are relative to.
    base_dir: Path | None = None

    def replace(self, **changes: Any) -> Config:
        """Return a copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def _build(cls: type[Any], section: str, values: Mapping[str, Any]) -> Any:
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(names))
    if unknown:
        msg = f'unknown parameter(s) in {section}: {", ".join(unknown)}'
        raise ParameterError(msg)
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        default = names[key].default
        if isinstance(value, bool) or value is None:
            msg = f'{section}.{key} must be a number, got {value!r}'
            raise ParameterError(msg)
        if isinstance(default, float) and isinstance(value, int):
            value = float(value)
        if isinstance(default, tuple):
            value = tuple(float(v) for v in value)
        kwargs[key] = value
    return cls(**kwargs)


def config_from_mapping(data: Mapping[str, Any], base_dir: Path | None = None) -> Config:
    """Build a :class:`Config` from a mapping with sections robot, guidance, mode, terrain.

    A ROS 2 parameter-file layout (``{node_or_/**: {ros__parameters: {...}}}``)
    is unwrapped first. Unknown sections or keys are refused by name.
    """
    data = _unwrap_ros(data)
    unknown = sorted(set(data) - {'robot', 'guidance', 'mode', 'terrain'})
    if unknown:
        msg = f'unknown parameter section(s): {", ".join(unknown)}'
        raise ParameterError(msg)
    robot = _build(RobotParams, 'robot', data.get('robot') or {})
    guidance = _build(GuidanceParams, 'guidance', data.get('guidance') or {})
    mode = _enum(Mode, 'mode', data.get('mode', Mode.ACTIVE.value))
    terrain = dict(data.get('terrain') or Config().terrain)
    return Config(robot=robot, guidance=guidance, mode=mode, terrain=terrain, base_dir=base_dir)


def _unwrap_ros(data: Mapping[str, Any]) -> Mapping[str, Any]:
    if len(data) == 1:
        (only,) = data.values()
        if isinstance(only, Mapping) and 'ros__parameters' in only:
            return only['ros__parameters'] or {}
    return data


def load_config(path: Path | str | None = None) -> Config:
    """Read a parameter YAML file (default: the package's ``config/walkassist.yaml``)."""
    import yaml

    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        text = path.read_text(encoding='utf-8')
    except OSError as err:
        msg = f'cannot read parameter file {path}: {err.strerror or err}'
        raise ParameterError(msg) from err
    try:
        data = yaml.load(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader)) or {}  # noqa: S506 - safe
    except yaml.YAMLError as err:
        msg = f'parameter file {path} is not valid YAML: {err}'
        raise ParameterError(msg) from err
    if not isinstance(data, Mapping):
        msg = f'parameter file {path} must hold a mapping, got {type(data).__name__}'
        raise ParameterError(msg)
    return config_from_mapping(data, base_dir=path.parent)
