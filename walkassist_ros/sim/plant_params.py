"""The simulated walker's own robot, terrain and user, apart from the controller's model (issue 14, item 1).

One set of parameters, mock_hardware's, describes the plant: ``plant.robot.*`` (mass, inertias,
wheel radius, half track; 0: the controller's ``robot.*``), ``plant.terrain.*`` (kind ''
: the controller's terrain map), ``user.*`` (the push F = mean (1 + ripple sin(2 pi t / period))
until ``release_after``) and the older ``plant.half_track_scale``. The same file serves
``ros2 run walkassist_ros mock_hardware --ros-args --params-file plant.yaml`` and
``walkassist sim --plant-params plant.yaml`` (:func:`walkassist_ros.rosparams.load_plant`).
:func:`plant_from_values` checks every value (finite, in its bounds, of its type) and builds
the plant; each failure is a ParameterError naming the parameter. Plain Python (no rclpy).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import BOUNDS, Config, RobotParams
from walkassist_ros.control.terrain import Terrain, terrain_from_config
from walkassist_ros.sim.user import UserForce

__all__ = ['PLANT_PARAMS', 'PLANT_ROBOT_KEYS', 'PlantModel', 'PlantParam', 'plant_from_values']

#: The robot fields a plant may have of its own (gravity is the planet's; I13 stays the model's).
PLANT_ROBOT_KEYS = ('mass', 'inertia_11', 'inertia_22', 'inertia_33', 'wheel_radius', 'half_track')
_TERRAIN_KINDS = ('sigmoid', 'flat', 'table')


@dataclass(frozen=True, slots=True)
class PlantParam:
    """One plant parameter: name, typed default, description, SI unit, inclusive bounds, choices."""

    name: str
    default: Any
    description: str
    unit: str = ''
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()

    def check(self, value: Any) -> None:
        """Raise ParameterError unless ``value`` has the default's type and lies in the bounds / choices."""
        if isinstance(self.default, str):
            if not isinstance(value, str):
                msg = f'{self.name} must be a string, got {value!r}'
                raise ParameterError(msg)
            if self.choices and value not in self.choices:
                msg = f'{self.name} must be one of {", ".join(repr(c) for c in self.choices)}, got {value!r}'
                raise ParameterError(msg)
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            msg = f'{self.name} must be a finite number, got {value!r}'
            raise ParameterError(msg)
        if (self.low is not None and value < self.low) or (self.high is not None and value > self.high):
            unit = f' {self.unit}' if self.unit else ''
            msg = f'{self.name} must lie in [{self.low:g}, {self.high:g}]{unit}, got {value!r}'
            raise ParameterError(msg)


def _robot_params() -> list[PlantParam]:
    out = []
    for key in PLANT_ROBOT_KEYS:
        bound = BOUNDS[f'robot.{key}']
        out.append(PlantParam(f'plant.robot.{key}', 0.0, f"the simulated walker's {key} (0: robot.{key}, the "
                              f"controller's model; else in [{bound.low:g}, {bound.high:g}])", bound.unit, 0.0,
                              bound.high))
    return out


#: Every plant parameter (mock_hardware declares them; ``walkassist sim --plant-params`` reads them).
PLANT_PARAMS: tuple[PlantParam, ...] = (
    *_robot_params(),
    PlantParam('plant.half_track_scale', 1.0, "deprecated (use plant.robot.half_track): the simulated walker's half "
               'track over robot.half_track', '', 0.5, 2.0),
    PlantParam('plant.terrain.kind', '', "the simulated walker's terrain: '' the controller's map (terrain.*); "
               'sigmoid, flat or table: the plant.terrain.* below', '', choices=('', *_TERRAIN_KINDS)),
    PlantParam('plant.terrain.height', 0.3, "height of the plant's sigmoid slope", 'm',
               BOUNDS['terrain.height'].low, BOUNDS['terrain.height'].high),
    PlantParam('plant.terrain.steepness', 2.0, "steepness of the plant's sigmoid slope", '1/m',
               BOUNDS['terrain.steepness'].low, BOUNDS['terrain.steepness'].high),
    PlantParam('plant.terrain.center', 3.0, "centre along y of the plant's sigmoid slope", 'm',
               BOUNDS['terrain.center'].low, BOUNDS['terrain.center'].high),
    PlantParam('plant.terrain.file', '', "CSV of surveyed y,z points of the plant's terrain (kind table; "
               'relative to the parameter file)'),
    PlantParam('user.mean', 10.0, 'mean handle force F0 of the user, F = F0 (1 + k sin(2 pi t / T))', 'N',
               -1000.0, 1000.0),
    PlantParam('user.ripple', 0.1, 'relative ripple k of the user force', '', -10.0, 10.0),
    PlantParam('user.period', 4.0, 'period T of the force ripple', 's', 1e-3, 1e6),
    PlantParam('user.release_after', -1.0, 'walk time at which the user lets go (negative: never)', 's', -1.0, 1e9),
)
_BY_NAME = {p.name: p for p in PLANT_PARAMS}


@dataclass(frozen=True, slots=True)
class PlantModel:
    """The simulated walker: its robot, its terrain (None: the controller's map) and its user."""

    robot: RobotParams
    terrain: Terrain | None
    user: UserForce
    #: The terrain description of ``terrain`` (None: the controller's).
    terrain_config: Mapping[str, Any] | None = None

    def differs(self, model: RobotParams) -> dict[str, tuple[float, float]]:
        """The robot fields where plant and model differ: name -> (plant, model)."""
        return {k: (getattr(self.robot, k), getattr(model, k)) for k in PLANT_ROBOT_KEYS
                if getattr(self.robot, k) != getattr(model, k)}


def _value(values: Mapping[str, Any], name: str) -> Any:
    param = _BY_NAME[name]
    value = values.get(name, param.default)
    if isinstance(param.default, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    param.check(value)
    return value


def plant_from_values(values: Mapping[str, Any], model: Config, base_dir: Path | None = None) -> PlantModel:
    """The plant from parameter values (missing names take their defaults) and the controller's ``model``.

    ``base_dir`` is where a relative ``plant.terrain.file`` lies. Raises ParameterError naming the
    parameter for a value of the wrong type, not finite or out of bounds.
    """
    for name in values:
        if name in _BY_NAME:
            _value(values, name)  # every value given is checked, also one that this plant does not use
    changes: dict[str, float] = {}
    for key in PLANT_ROBOT_KEYS:
        value = _value(values, f'plant.robot.{key}')
        if value != 0.0:
            bound = BOUNDS[f'robot.{key}']
            if not bound.contains(value):
                msg = f'plant.robot.{key} must be 0 (the model) or lie in {bound}, got {value!r}'
                raise ParameterError(msg)
            changes[key] = value
    scale = _value(values, 'plant.half_track_scale')
    if scale != 1.0:
        if 'half_track' in changes:
            msg = ('plant.half_track_scale and plant.robot.half_track both set: give plant.robot.half_track '
                   '(plant.half_track_scale is deprecated)')
            raise ParameterError(msg)
        changes['half_track'] = model.robot.half_track * scale
    try:
        robot = dataclasses.replace(model.robot, **changes)
    except ParameterError as err:
        msg = f'plant: {err}'
        raise ParameterError(msg) from None
    kind = _value(values, 'plant.terrain.kind')
    terrain: Terrain | None = None
    terrain_config: dict[str, Any] | None = None
    if kind:
        if kind == 'flat':
            terrain_config = {'kind': 'flat'}
        elif kind == 'table':
            file = _value(values, 'plant.terrain.file')
            if not file:
                msg = "plant.terrain.file must name a CSV file for plant.terrain.kind 'table'"
                raise ParameterError(msg)
            terrain_config = {'kind': 'table', 'file': file}
        else:
            terrain_config = {'kind': 'sigmoid', **{k: _value(values, f'plant.terrain.{k}')
                                                    for k in ('height', 'steepness', 'center')}}
        try:
            terrain = terrain_from_config(terrain_config, base_dir)
        except ParameterError as err:
            msg = f'plant.terrain: {err}'
            raise ParameterError(msg) from None
        except (OSError, ValueError, TypeError) as err:
            msg = f'plant.terrain: invalid terrain ({type(err).__name__}: {err})'
            raise ParameterError(msg) from None
    release = _value(values, 'user.release_after')
    user = UserForce(_value(values, 'user.mean'), _value(values, 'user.ripple'), _value(values, 'user.period'),
                     math.inf if release < 0 else float(release))
    return PlantModel(robot, terrain, user, terrain_config)
