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
    'BOUNDS',
    'Bound',
    'Config',
    'GuidanceParams',
    'IndexEvaluation',
    'LoadParams',
    'Mode',
    'ProgressParams',
    'RobotParams',
    'config_from_mapping',
    'load_config',
    'DEFAULT_CONFIG',
    'MAX_SPEED_SCALING',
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


@dataclass(frozen=True, slots=True)
class Bound:
    """The interval a parameter must lie in, in its SI unit; an open end excludes its value."""

    low: float
    high: float
    #: SI unit of the parameter ('' for dimensionless), for messages.
    unit: str = ''
    low_open: bool = False
    high_open: bool = False

    def contains(self, value: float) -> bool:
        """Whether ``value`` is a finite number within the interval."""
        if not math.isfinite(value):
            return False
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        """The interval as ``[low, high]``, round brackets at open ends, with the unit."""
        text = f'{"(" if self.low_open else "["}{self.low:g}, {self.high:g}{")" if self.high_open else "]"}'
        return f'{text} {self.unit}' if self.unit else text


_TWO_PI = 2.0 * math.pi

#: The bounds of every numeric parameter of the Config, by dotted name (``tf_search``: each end).
#: They hold every value used in config/, test/ and docs/, and are finite so that no parameter can ask
#: the guidance for an unbounded amount of work or memory (the search sizes) or for a non-finite
#: number (masses, gains, times). The node descriptors (``nodes/params.config_param_specs``) use them.
#: cost_samples stops at 200: its Gauss-Legendre rule is computed once per value (an eigenvalue
#: problem of that size, about 0.5 s at 1000 on the robot PC) and it integrates a quintic's speed.
BOUNDS: dict[str, Bound] = {
    'robot.mass': Bound(1.0, 1000.0, 'kg'),
    'robot.inertia_11': Bound(1e-3, 1000.0, 'kg m^2'),
    'robot.inertia_22': Bound(1e-3, 1000.0, 'kg m^2'),
    'robot.inertia_33': Bound(1e-3, 1000.0, 'kg m^2'),
    'robot.inertia_13': Bound(-1000.0, 1000.0, 'kg m^2'),
    'robot.wheel_radius': Bound(0.01, 1.0, 'm'),
    'robot.half_track': Bound(0.05, 2.0, 'm'),
    'robot.gravity': Bound(1.0, 30.0, 'm/s^2'),
    'guidance.period': Bound(0.01, 10.0, 's'),
    'guidance.v_bar': Bound(0.01, 5.0, 'm/s'),
    'guidance.omega_bar': Bound(0.01, 10.0, 'rad/s'),
    'guidance.force_tol': Bound(0.0, 100.0, 'N'),
    'guidance.v_tol': Bound(1e-3, 1.0, 'm/s'),
    'guidance.p_min': Bound(0.0, 100.0),
    'guidance.p_max': Bound(0.0, 100.0),
    'guidance.beta': Bound(0.5, 1.0, low_open=True, high_open=True),
    'guidance.rho_d': Bound(0.5, 1.0, high_open=True),
    'guidance.rho_i': Bound(1.0, 2.0, low_open=True),
    'guidance.gamma': Bound(0.01, 100.0, 's'),
    'guidance.max_iterations': Bound(1, 10000),
    'guidance.turn_radius': Bound(0.1, 100.0, 'm'),
    'guidance.max_arc_angle': Bound(0.01, _TWO_PI, 'rad'),
    'guidance.period_samples': Bound(3, 1000),
    'guidance.cost_samples': Bound(8, 200),
    'guidance.tf_search': Bound(0.01, 100.0),
    'guidance.tf_candidates': Bound(8, 200),
    'guidance.waypoint_tolerance': Bound(1e-4, 10.0, 'm'),
    'guidance.standstill_speed': Bound(1e-4, 1.0, 'm/s'),
    'guidance.release_gain': Bound(1e-3, 100.0, 'N m s/rad'),
    'guidance.hold_gain': Bound(1e-3, 1000.0, 'N m s/rad'),
    'guidance.torque_limit': Bound(0.01, 1000.0, 'N m'),
    'guidance.goal_deceleration': Bound(0.01, 10.0, 'm/s^2'),
    'guidance.max_route_length': Bound(1.0, 10000.0, 'm'),
    'guidance.step_budget': Bound(1e-9, 10.0, 's'),
    'progress.min_advance': Bound(1e-3, 10.0, 'm'),
    'progress.stall_warn': Bound(0.01, 600.0, 's'),
    'progress.stall_error': Bound(0.01, 600.0, 's'),
    'progress.regress_warn': Bound(1e-3, 100.0, 'm'),
    'progress.regress_error': Bound(1e-3, 100.0, 'm'),
    'progress.off_path_warn': Bound(1e-3, 100.0, 'm'),
    'progress.off_path_error': Bound(1e-3, 100.0, 'm'),
    'progress.max_replans': Bound(0, 100),
    'progress.max_restarts': Bound(0, 10000),
    'progress.restart_window': Bound(0.01, 3600.0, 's'),
    'progress.arrival_slip': Bound(0.01, 3600.0, 's'),
    'progress.arrival_time': Bound(0.01, 3600.0, 's'),
    'load.max_payload': Bound(0.0, 500.0, 'kg'),
    'load.min_mass': Bound(1.0, 1000.0, 'kg'),
    'load.window': Bound(0.01, 10.0, 's'),
    'load.memory': Bound(0.05, 600.0, 's'),
    'load.min_excitation': Bound(0.01, 10.0, 'm/s^2'),
    'load.min_speed': Bound(0.0, 1.0, 'm/s'),
    'load.noise': Bound(0.01, 1000.0, 'N'),
    'load.prior_stddev': Bound(0.1, 1000.0, 'kg'),
    'load.deadband': Bound(0.0, 100.0, 'kg'),
    'load.max_gap': Bound(1e-3, 10.0, 's'),
    'load.reset_residual': Bound(1.0, 1e6),
    'terrain.height': Bound(-10.0, 10.0, 'm'),
    'terrain.steepness': Bound(1e-3, 100.0, '1/m'),
    'terrain.center': Bound(-10000.0, 10000.0, 'm'),
}

#: Largest speed scaling a = rho_i^n (and smallest 1/a = rho_d^n) the gain loops may reach at their
#: bound n = max_iterations [1]: beyond it a plan is sped up or slowed down absurdly (and rho^n could
#: overflow or vanish). The defaults reach 1.02^200 = 52 and 0.98^200 = 0.018.
MAX_SPEED_SCALING = 1e6


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_bound(name: str, value: object, *, integer: bool = False) -> None:
    """Raise ParameterError unless ``value`` is a number (an integer if asked) within BOUNDS[name]."""
    bound = BOUNDS[name]
    if integer:
        if not isinstance(value, int) or isinstance(value, bool):
            msg = f'{name} must be an integer in {bound}, got {value!r}'
            raise ParameterError(msg)
    elif not (_is_number(value) and math.isfinite(value)):  # type: ignore[arg-type]
        msg = f'{name} must be a finite number in {bound}, got {value!r}'
        raise ParameterError(msg)
    if not bound.contains(value):  # type: ignore[arg-type]
        msg = f'{name} must lie in {bound}, got {value!r}'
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
        """Validate every field against its bounds (:data:`BOUNDS`)."""
        for f in dataclasses.fields(self):
            _check_bound(f'robot.{f.name}', getattr(self, f.name))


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
    #: Longest route the guidance plans or follows, m: a planned path, the polyline of a route that
    #: is set, and the distance from the walker to its current waypoint. Not in the paper; 100 m is
    #: far beyond a walk between two rooms, and keeps every plan's numbers finite.
    max_route_length: float = 100.0
    #: Longest time a guidance step may compute, s (time.perf_counter; the step takes the smaller of
    #: this and the period): past it the step is cut short and brakes (GuidanceOutput.overrun). Not in the
    #: paper; a step takes about 1 ms, the default leaves the rest of the 0.25 s period to the torque law.
    step_budget: float = 0.1

    def __post_init__(self) -> None:
        """Validate every field against its bounds (:data:`BOUNDS`), then the relations between fields."""
        for f in dataclasses.fields(self):
            name = f'guidance.{f.name}'
            if name not in BOUNDS:
                continue
            value = getattr(self, f.name)
            if f.name == 'tf_search':
                if not (isinstance(value, tuple) and len(value) == 2):
                    msg = f'guidance.tf_search must be (low, high) with 0 < low < high, got {value!r}'
                    raise ParameterError(msg)
                for end in value:
                    _check_bound(name, end)
            else:
                _check_bound(name, value, integer=isinstance(f.default, int))
        lo, hi = self.tf_search
        if not lo < hi:
            msg = f'guidance.tf_search must be (low, high) with 0 < low < high, got {self.tf_search!r}'
            raise ParameterError(msg)
        if self.p_min > self.p_max:
            msg = f'guidance.p_min ({self.p_min}) must not exceed guidance.p_max ({self.p_max})'
            raise ParameterError(msg)
        limit = math.log(MAX_SPEED_SCALING)
        n = self.max_iterations
        if n * math.log(self.rho_i) > limit:
            msg = (f'guidance.rho_i ** guidance.max_iterations ({self.rho_i:g} ** {n}) must be at most '
                   f'{MAX_SPEED_SCALING:g}, the largest speed scaling of the gain loop')
            raise ParameterError(msg)
        if -n * math.log(self.rho_d) > limit:
            msg = (f'guidance.rho_d ** guidance.max_iterations ({self.rho_d:g} ** {n}) must be at least '
                   f'{1.0 / MAX_SPEED_SCALING:g}, the smallest speed scaling of the gain loop')
            raise ParameterError(msg)
        if self.waypoint_turn_rate not in ('zero', 'path'):
            msg = f"guidance.waypoint_turn_rate must be 'zero' or 'path', got {self.waypoint_turn_rate!r}"
            raise ParameterError(msg)
        if not isinstance(self.index_evaluation, IndexEvaluation):
            object.__setattr__(self, 'index_evaluation', _enum(IndexEvaluation, 'guidance.index_evaluation',
                                                               self.index_evaluation))


@dataclass(frozen=True, slots=True)
class ProgressParams:
    """Criteria of the progress monitor (walkassist_ros/control/progress.py; not in the paper, all ours).

    Times are pushed time [s] (periods in which the user pushes with at least F_tol and the
    guidance guides, starts or holds), distances m. The defaults: the nominal walk advances
    0.05 m in about 0.2 s at 0.3 m/s, so 2 s without it (an average below 0.025 m/s, under
    v_tol) is a stall, and 4 s, 16 periods, stops the walker; every nominal, noisy, paused and
    mis-mapped run of the test suite stays well within them (docs/nodes.md, progress monitor).
    """

    #: Distance to go must fall by this much to count as progress, m.
    min_advance: float = 0.05
    #: Pushed time without progress that warns, s.
    stall_warn: float = 2.0
    #: Pushed time without progress that is an ERROR (the guidance stops and holds), s.
    stall_error: float = 4.0
    #: Distance to go above its smallest value on the route that warns (moving away from the waypoint), m.
    regress_warn: float = 0.25
    #: Distance to go above its smallest value that is an ERROR, m.
    regress_error: float = 0.5
    #: Cross-track error from the reference path that warns and re-plans from the current pose, m.
    off_path_warn: float = 0.5
    #: Cross-track error that is an ERROR, m.
    off_path_error: float = 1.5
    #: Re-plans from the current pose allowed per route (off the path again after the last: ERROR).
    max_replans: int = 2
    #: Entries into START from GUIDE (slowed below v_tol under a push) within restart_window that warn when
    #: exceeded.
    max_restarts: int = 3
    #: Window of pushed time over which the starts are counted, s.
    restart_window: float = 20.0
    #: Planned arrival later than the earliest planned on the route by more than this warns, s.
    arrival_slip: float = 30.0
    #: Pushed time for which the arrival must stay late by arrival_slip to warn, s.
    arrival_time: float = 8.0
    #: What the guidance does at ERROR: 'stop' (brake to a standstill and hold until a new route or pose)
    #: or 'report' (diagnose only; the guidance goes on).
    on_error: str = 'stop'

    def __post_init__(self) -> None:
        """Validate every field against its bounds (:data:`BOUNDS`), then the relations between fields."""
        for f in dataclasses.fields(self):
            name = f'progress.{f.name}'
            if name in BOUNDS:
                _check_bound(name, getattr(self, f.name), integer=isinstance(f.default, int))
        for what in ('stall', 'regress', 'off_path'):
            warn, error = getattr(self, f'{what}_warn'), getattr(self, f'{what}_error')
            if warn > error:
                msg = f'progress.{what}_warn ({warn:g}) must not exceed progress.{what}_error ({error:g})'
                raise ParameterError(msg)
        if self.on_error not in ('stop', 'report'):
            msg = f"progress.on_error must be 'stop' or 'report', got {self.on_error!r}"
            raise ParameterError(msg)


@dataclass(frozen=True, slots=True)
class LoadParams:
    """The online estimate of the walker's effective mass, eqs. (L1)-(L6) of docs/load.md (not in the paper).

    The model's ``robot.mass`` is the prior; the estimate is bounded to
    [``min_mass``, robot.mass + ``max_payload``] and used wherever the model's mass enters
    (gravity compensation (13), the gains (20), the goal braking, the holding brake's push).
    """

    #: Estimate the load online (false: the model's robot.mass throughout, as the paper).
    enabled: bool = True
    #: Largest mass beyond robot.mass the estimate may reach, kg (a bag, a user leaning on the walker).
    max_payload: float = 20.0
    #: Smallest mass the estimate may reach, kg (one above robot.mass counts as robot.mass).
    min_mass: float = 15.0
    #: Length of the integration window of eq. (L2), s: one update per window.
    window: float = 0.25
    #: Time constant of the forgetting, s: lambda = exp(-window / memory), eq. (L4).
    memory: float = 1.0
    #: Smallest |mean specific force along the heading| over a window that updates the estimate, m/s^2
    #: (the excitation: on flat ground at a steady speed m cannot be told from the push).
    min_excitation: float = 0.1
    #: Slowest walking speed at which a sample counts, m/s (standing: the brakes, not the drives, may hold).
    min_speed: float = 0.02
    #: Standard deviation of the window-mean force residual of eq. (L3), N (force sensor, torques, friction).
    noise: float = 2.0
    #: Standard deviation of the prior robot.mass, kg: the initial (and largest) P of eq. (L4) is its square.
    prior_stddev: float = 10.0
    #: Estimates within this of robot.mass use robot.mass itself, kg, eq. (L6): the model is kept while it is right.
    deadband: float = 0.5
    #: Longest interval between two samples within a window, s (a longer one restarts the window).
    max_gap: float = 0.1
    #: Residuals beyond this many ``noise`` in two windows in a row (one sign) reset P to the prior's: the load changed.
    reset_residual: float = 4.0

    def __post_init__(self) -> None:
        """Validate every number against its bounds (:data:`BOUNDS`)."""
        if not isinstance(self.enabled, bool):
            msg = f'load.enabled must be true or false, got {self.enabled!r}'
            raise ParameterError(msg)
        for f in dataclasses.fields(self):
            if f.name != 'enabled':
                _check_bound(f'load.{f.name}', getattr(self, f.name))

    def bounds(self, robot: RobotParams) -> tuple[float, float]:
        """The interval [kg] of the estimate: [min(min_mass, robot.mass), robot.mass + max_payload]."""
        return min(self.min_mass, robot.mass), robot.mass + self.max_payload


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
    #: The progress monitor's criteria (section ``progress``).
    progress: ProgressParams = field(default_factory=ProgressParams)
    #: The online load estimate (docs/load.md); its bounds relative to ``robot.mass``.
    load: LoadParams = field(default_factory=LoadParams)
    #: Terrain description for :func:`walkassist_ros.control.terrain.terrain_from_config`.
    terrain: Mapping[str, Any] = field(
        default_factory=lambda: {'kind': 'sigmoid', 'height': 0.3, 'steepness': 2.0, 'center': 3.0})
    #: Directory that relative file names in the terrain description are relative to.
    base_dir: Path | None = None

    def __post_init__(self) -> None:
        """Validate the sigmoid terrain's numbers against their bounds (the rest is terrain_from_config's)."""
        terrain = self.terrain
        if isinstance(terrain, Mapping) and terrain.get('kind', 'sigmoid') == 'sigmoid':
            for key in ('height', 'steepness', 'center'):
                if key in terrain:
                    _check_bound(f'terrain.{key}', terrain[key])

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
        if isinstance(default, bool):
            if not isinstance(value, bool):
                msg = f'{section}.{key} must be true or false, got {value!r}'
                raise ParameterError(msg)
        elif isinstance(value, bool) or value is None:
            msg = f'{section}.{key} must be a number, got {value!r}'
            raise ParameterError(msg)
        if isinstance(default, float) and isinstance(value, int):
            value = float(value)
        if isinstance(default, tuple):
            value = tuple(float(v) for v in value)
        kwargs[key] = value
    return cls(**kwargs)


def config_from_mapping(data: Mapping[str, Any], base_dir: Path | None = None) -> Config:
    """Build a :class:`Config` from a mapping with sections robot, guidance, mode, terrain, progress, load.

    A ROS 2 parameter-file layout (``{node_or_/**: {ros__parameters: {...}}}``)
    is unwrapped first. Unknown sections or keys are refused by name.
    """
    data = _unwrap_ros(data)
    unknown = sorted(set(data) - {'robot', 'guidance', 'mode', 'terrain', 'progress', 'load'})
    if unknown:
        msg = f'unknown parameter section(s): {", ".join(unknown)}'
        raise ParameterError(msg)
    robot = _build(RobotParams, 'robot', data.get('robot') or {})
    guidance = _build(GuidanceParams, 'guidance', data.get('guidance') or {})
    load = _build(LoadParams, 'load', data.get('load') or {})
    mode = _enum(Mode, 'mode', data.get('mode', Mode.ACTIVE.value))
    terrain = dict(data.get('terrain') or Config().terrain)
    progress = _build(ProgressParams, 'progress', data.get('progress') or {})
    return Config(robot=robot, guidance=guidance, mode=mode, terrain=terrain, progress=progress, load=load,
                  base_dir=base_dir)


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
