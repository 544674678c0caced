"""What the walker's nodes take from a ROS 2 parameter file: checked names, the Config, the planner's route.

:func:`load_config` builds the library :class:`~walkassist_ros.control.params.Config`
that ``mpc_controller`` (the node that runs the guidance) would run with: the sections
applied as ROS applies them (:func:`walkassist_ros.rosparams.node_parameters`), a parameter
no walker node declares is an error naming it (:func:`check_sections`, with the names
each node declares, :func:`known_names`), every value checked against its bounds.
:func:`route_from_file` reads the planner's start and goal. Every failure is a
ParameterError of one line naming the file.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from functools import cache
from pathlib import Path
from typing import Any

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import DEFAULT_CONFIG, Config
from walkassist_ros.rosparams import (
    ROS_NAMES,
    config_from_values,
    config_names,
    node_parameters,
    parse_file,
    section_pattern,
)

__all__ = ['WALKER_NODES', 'check_known', 'check_sections', 'known_names', 'load_config', 'load_plant',
           'plant_values', 'route_from_file']


#: The walker's nodes (their names as they run), whose sections of a parameter file are checked.
WALKER_NODES = ('mpc_controller', 'planner', 'mock_hardware', 'recorder', 'wheel_drives', 'force_sensor',
                'slope_sensor')


@cache
def known_names(node: str = 'mpc_controller') -> frozenset[str]:
    """Every parameter the walker node ``node`` declares (rclpy's own included); empty for another node."""
    from walkassist_ros.nodes.governor import GOVERNOR_ROBOT_SPECS, GOVERNOR_SPECS

    names = set(ROS_NAMES)
    if node == 'mpc_controller':
        from walkassist_ros.nodes.mpc_controller import NODE_SPECS

        names |= config_names() | {s.name for s in (*NODE_SPECS, *GOVERNOR_SPECS, *GOVERNOR_ROBOT_SPECS)}
    elif node == 'planner':
        from walkassist_ros.nodes.planner import NODE_SPECS as PLANNER_SPECS

        names |= config_names() | {s.name for s in PLANNER_SPECS}
    elif node == 'mock_hardware':
        from walkassist_ros.nodes.mock_hardware import mock_param_specs

        names |= config_names() | {s.name for s in (*mock_param_specs(), *GOVERNOR_SPECS)}
    elif node == 'recorder':
        from walkassist_ros.nodes.recorder import _specs as recorder_specs

        names |= {s.name for s in recorder_specs()}
    elif node in ('wheel_drives', 'force_sensor', 'slope_sensor'):
        import importlib

        module = importlib.import_module(f'walkassist_ros.nodes.{node}')
        names |= {s.name for s in module._specs()}  # noqa: SLF001 - the node's own parameter list
    else:
        return frozenset()
    return frozenset(names)


def check_sections(path: Path, sections: Iterable[tuple[str, Mapping[str, Any]]]) -> None:
    """Refuse a parameter that the walker nodes a section applies to do not declare (one line naming it).

    A section for one walker node is checked against that node's parameters, a wildcard
    section (``/**``) against those of every walker node it matches; sections for other
    nodes are left to them.
    """
    for section, values in sections:
        pattern = section_pattern(section)
        nodes = [n for n in WALKER_NODES if pattern.match(f'/{n}')]
        if not nodes:
            continue
        known: set[str] = set()
        for n in nodes:  # the nodes' modules are imported only while a name is still unknown
            known |= known_names(n)
            if all(name in known or name.startswith('qos_overrides.') for name in values):
                break
        check_known(path, values, frozenset(known), section if len(nodes) > 1 else nodes[0])


def check_known(path: Path, values: Mapping[str, Any], known: frozenset[str], node: str) -> None:
    """Raise ParameterError naming the first parameter of ``values`` that ``node`` does not declare."""
    unknown = sorted(n for n in values if n not in known and not n.startswith('qos_overrides.'))
    if not unknown:
        return
    name = unknown[0]
    inside = sorted(k for k in known if k.startswith(f'{name}.'))
    if inside:
        msg = (f'{path}: {name} is a section of parameters ({", ".join(inside[:3])}, ...) in {node}, '
               f'not a value (got {values[name]!r})')
        raise ParameterError(msg)
    import difflib

    close = difflib.get_close_matches(name, sorted(known), n=3, cutoff=0.75)
    hint = f'did you mean {" or ".join(repr(c) for c in close)}?' if close else \
        'no walker node declares it (docs/nodes.md lists their parameters)'
    msg = (f'{path}: unknown parameter {name!r} for {node}'
           + (f' (and {len(unknown) - 1} more)' if len(unknown) > 1 else '') + f'; {hint}')
    raise ParameterError(msg)


def load_config(path: str | os.PathLike[str] | None = None, node: str = 'mpc_controller') -> Config:
    """The library Config that ``node`` would run with, from a ROS 2 parameter file (default: the package's).

    Sections are applied as ROS applies them (see :func:`node_parameters`); a
    parameter the walker's controller does not declare is refused by name.
    """
    path = Path(path) if path is not None else DEFAULT_CONFIG
    sections = parse_file(path)
    check_sections(path, sections)
    return config_from_values(path, node_parameters(sections, node))


Pose = tuple[float, float, float]


def route_from_file(path: str | os.PathLike[str] | None) -> tuple[Pose | None, Pose | None]:
    """(start, goal) [m, m, rad] the planner's parameters in the file give (None where they give none).

    The goal when ``goal.enabled`` is true (``goal.x``, ``goal.y``, ``goal.theta``), the start
    when ``start.from_odom`` is false (``start.x``, ``start.y``, ``start.theta``); a missing
    coordinate takes the planner's default.
    """
    if path is None:
        return None, None
    from walkassist_ros.nodes.planner import NODE_SPECS as PLANNER_SPECS

    defaults = {s.name: s.default for s in PLANNER_SPECS}
    values = {**defaults, **node_parameters(parse_file(path), 'planner')}

    def pose(prefix: str) -> tuple[float, float, float]:
        out = []
        for axis in ('x', 'y', 'theta'):
            v = values[f'{prefix}.{axis}']
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                msg = f'{path}: {prefix}.{axis} must be a number, got {v!r}'
                raise ParameterError(msg)
            out.append(float(v))
        return out[0], out[1], out[2]

    goal = pose('goal') if values.get('goal.enabled') is True else None
    start = pose('start') if values.get('start.from_odom') is False else None
    return start, goal


def plant_values(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The plant's parameters (``plant.*``, ``user.*``) that mock_hardware takes from a ROS 2 parameter file.

    Sections apply as for the node; a parameter no walker node declares is refused by name, as is
    a file without any plant or user parameter. A relative ``plant.terrain.file`` is made absolute
    (relative to the file's directory).
    """
    path = Path(path)
    sections = parse_file(path)
    check_sections(path, sections)
    values = {k: v for k, v in node_parameters(sections, 'mock_hardware').items()
              if k.startswith(('plant.', 'user.'))}
    if not values:
        msg = (f'{path}: no plant.* or user.* parameters for mock_hardware (sections /**, mock_hardware or a '
               'wildcard matching it); e.g. `/**: ros__parameters: plant: robot: mass: 39.0`')
        raise ParameterError(msg)
    file = values.get('plant.terrain.file')
    if isinstance(file, str) and file and not Path(file).is_absolute():
        values['plant.terrain.file'] = str(path.parent / file)
    return values


def load_plant(path: str | os.PathLike[str], model: Config) -> Any:
    """The simulated walker (:class:`~walkassist_ros.sim.plant_params.PlantModel`) of a plant parameter file.

    ``model`` is the controller's Config (``plant.robot.*`` = 0 and ``plant.terrain.kind`` '' take
    its values). Every value is checked; a failure is a ParameterError of one line naming the file
    and the parameter.
    """
    from walkassist_ros.sim.plant_params import plant_from_values

    values = plant_values(path)
    try:
        return plant_from_values(values, model, Path(path).parent)
    except ParameterError as err:
        msg = f'{path}: {err}'
        raise ParameterError(msg) from None
