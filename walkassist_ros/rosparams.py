"""ROS 2 parameter files read by ROS's own parser (rcl_yaml_param_parser), for the command line.

A node started with ``--ros-args --params-file FILE`` has FILE parsed by rcl's C
parser, whose rules differ from PyYAML's: ``1.0e300`` and ``1e300`` are numbers
(PyYAML reads them as strings), ``yes``/``on`` are booleans, a sequence holds one
type, and a file must be ``node_name: ros__parameters: ...`` sections. So that the
``walkassist`` commands accept exactly the files the nodes accept and read the same
values from them, :func:`parse_file` calls that parser (``librcl_yaml_param_parser``,
which the rclpy wheels ship) through ctypes and :func:`node_parameters` applies the
sections to one node as rclcpp and rclpy do: every section whose name matches the
node's fully qualified name (``/**``, ``/**/name``, ``/ns/*``, ``name``, ...), in
file order, a later one overriding an earlier one.

:func:`load_config` builds the library :class:`~walkassist_ros.control.params.Config`
from the parameters of ``mpc_controller`` (the node that runs the guidance): a
parameter no walker node declares is an error naming it, every value is checked
against its bounds. Every failure is a ParameterError of one line naming the file.
"""

from __future__ import annotations

import ctypes
import dataclasses
import os
import re
import sys
import threading
from collections.abc import Iterable, Mapping
from functools import cache
from pathlib import Path
from typing import Any

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import (
    DEFAULT_CONFIG,
    Config,
    GuidanceParams,
    LoadParams,
    RobotParams,
    config_from_mapping,
)

__all__ = ['WALKER_NODES', 'check_sections', 'config_names', 'known_names', 'load_config', 'load_plant',
           'node_parameters', 'parse_file', 'plant_values', 'route_from_file']

#: Parameters every rclpy node has.
_ROS_NAMES = frozenset({'use_sim_time', 'start_type_description_service'})
_TERRAIN_KEYS = ('kind', 'height', 'steepness', 'center', 'file')
_LOCK = threading.Lock()


class _Alloc(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p), ('reallocate', ctypes.c_void_p),
                ('zero_allocate', ctypes.c_void_p), ('state', ctypes.c_void_p)]


class _Array(ctypes.Structure):
    _fields_ = [('values', ctypes.c_void_p), ('size', ctypes.c_size_t)]


class _StringArray(ctypes.Structure):
    _fields_ = [('size', ctypes.c_size_t), ('data', ctypes.POINTER(ctypes.c_char_p)), ('allocator', _Alloc)]


class _Variant(ctypes.Structure):
    _fields_ = [('bool_value', ctypes.POINTER(ctypes.c_bool)), ('integer_value', ctypes.POINTER(ctypes.c_int64)),
                ('double_value', ctypes.POINTER(ctypes.c_double)), ('string_value', ctypes.c_char_p),
                ('byte_array_value', ctypes.POINTER(_Array)), ('bool_array_value', ctypes.POINTER(_Array)),
                ('integer_array_value', ctypes.POINTER(_Array)), ('double_array_value', ctypes.POINTER(_Array)),
                ('string_array_value', ctypes.POINTER(_StringArray))]


class _NodeParams(ctypes.Structure):
    _fields_ = [('parameter_names', ctypes.POINTER(ctypes.c_char_p)),
                ('parameter_values', ctypes.POINTER(_Variant)), ('num_params', ctypes.c_size_t),
                ('capacity_params', ctypes.c_size_t)]


class _Params(ctypes.Structure):
    _fields_ = [('node_names', ctypes.POINTER(ctypes.c_char_p)), ('params', ctypes.POINTER(_NodeParams)),
                ('num_nodes', ctypes.c_size_t), ('capacity_nodes', ctypes.c_size_t), ('allocator', _Alloc)]


class _ErrorString(ctypes.Structure):
    _fields_ = [('str', ctypes.c_char * 1024)]


def _find_library(name: str) -> Path:
    prefixes = [sys.prefix, *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)]
    for prefix in prefixes:
        candidate = Path(prefix) / 'lib' / f'lib{name}.so'
        if prefix and candidate.is_file():
            return candidate
    msg = f'cannot read ROS parameter files: lib{name}.so (ROS 2 rcl) not found under {", ".join(prefixes)}'
    raise ParameterError(msg)


@cache
def _libs() -> tuple[Any, Any]:
    """librcl_yaml_param_parser and librcutils, with their function signatures."""
    import rclpy._rclpy_pybind11  # noqa: F401 - loads rcutils and libyaml, which the parser links against

    parser = ctypes.CDLL(str(_find_library('rcl_yaml_param_parser')))
    utils = ctypes.CDLL(str(_find_library('rcutils')))
    utils.rcutils_get_default_allocator.restype = _Alloc
    utils.rcutils_get_error_string.restype = _ErrorString
    parser.rcl_yaml_node_struct_init.restype = ctypes.POINTER(_Params)
    parser.rcl_yaml_node_struct_init.argtypes = [_Alloc]
    parser.rcl_parse_yaml_file.argtypes = [ctypes.c_char_p, ctypes.POINTER(_Params)]
    parser.rcl_parse_yaml_file.restype = ctypes.c_bool
    parser.rcl_yaml_node_struct_fini.argtypes = [ctypes.POINTER(_Params)]
    return parser, utils


def _array(arr: Any, ctype: Any) -> list[Any]:
    values = ctypes.cast(arr.values, ctypes.POINTER(ctype))
    return [values[i] for i in range(arr.size)]


def _value(v: _Variant) -> Any:
    if v.bool_value:
        return bool(v.bool_value[0])
    if v.integer_value:
        return int(v.integer_value[0])
    if v.double_value:
        return float(v.double_value[0])
    if v.string_value is not None:
        return v.string_value.decode('utf-8', 'replace')
    if v.bool_array_value:
        return [bool(b) for b in _array(v.bool_array_value[0], ctypes.c_bool)]
    if v.integer_array_value:
        return [int(i) for i in _array(v.integer_array_value[0], ctypes.c_int64)]
    if v.double_array_value:
        return [float(d) for d in _array(v.double_array_value[0], ctypes.c_double)]
    if v.byte_array_value:
        return bytes(_array(v.byte_array_value[0], ctypes.c_uint8))
    if v.string_array_value:
        arr = v.string_array_value[0]
        return [arr.data[i].decode('utf-8', 'replace') for i in range(arr.size)]
    return None


def parse_file(path: str | os.PathLike[str]) -> list[tuple[str, dict[str, Any]]]:
    """(section name, {dotted parameter name: value}) of each node section of a ROS 2 parameter file, in order.

    Raises ParameterError (one line naming ``path``) when the file cannot be read or rcl refuses it.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        msg = f'{path}: cannot read the parameter file ({err.strerror or err})'
        raise ParameterError(msg) from None
    try:
        raw.decode('utf-8')
    except UnicodeDecodeError as err:
        line = raw[:err.start].count(b'\n') + 1
        msg = f'{path}: not UTF-8 text (byte {raw[err.start]:#04x} on line {line}); a parameter file is UTF-8 YAML'
        raise ParameterError(msg) from None
    parser, utils = _libs()
    with _LOCK:
        params = parser.rcl_yaml_node_struct_init(utils.rcutils_get_default_allocator())
        if not params:
            msg = f'{path}: cannot read the parameter file (rcl could not allocate)'
            raise ParameterError(msg)
        try:
            if not parser.rcl_parse_yaml_file(os.fsencode(path), params):
                text = utils.rcutils_get_error_string().str.decode('utf-8', 'replace')
                utils.rcutils_reset_error()
                text = re.sub(r', at \S+:\d+$', '', text.strip()).strip()
                msg = (f'{path}: not a ROS 2 parameter file ({text}); expected sections '
                       '`node_name: ros__parameters: {name: value}`, e.g. `/**:`')
                raise ParameterError(msg)
            p = params[0]
            out: list[tuple[str, dict[str, Any]]] = []
            for i in range(p.num_nodes):
                node = p.params[i]
                values = {node.parameter_names[k].decode('utf-8', 'replace'): _value(node.parameter_values[k])
                          for k in range(node.num_params)}
                out.append((p.node_names[i].decode('utf-8', 'replace'), values))
            return out
        finally:
            parser.rcl_yaml_node_struct_fini(params)


def _pattern(section: str) -> re.Pattern[str]:
    """The fully qualified node names a section name stands for (rclcpp's wildcard rules)."""
    name = section if section.startswith('/') else f'/{section}'
    out = ''
    i = 0
    while i < len(name):
        if name.startswith('/**', i):
            out += r'(/[^/]+)*'
            i += 3
        elif name.startswith('/*', i):
            out += r'/[^/]+'
            i += 2
        else:
            out += re.escape(name[i])
            i += 1
    return re.compile(out + r'\Z')


def node_parameters(sections: Iterable[tuple[str, Mapping[str, Any]]], node: str,
                    namespace: str = '/') -> dict[str, Any]:
    """The parameters the node ``namespace/node`` takes from ``sections``: matching sections in order, later wins."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    fqn = f'{ns}/{node}'
    out: dict[str, Any] = {}
    for section, values in sections:
        if _pattern(section).match(fqn):
            out.update(values)
    return out


def config_names() -> frozenset[str]:
    """The parameter names of the library Config (``mode``, ``robot.*``, ``guidance.*``, ``load.*``, ``terrain.*``)."""
    names = {'mode'}
    names |= {f'robot.{f.name}' for f in dataclasses.fields(RobotParams)}
    names |= {f'guidance.{f.name}' for f in dataclasses.fields(GuidanceParams)}
    names |= {f'load.{f.name}' for f in dataclasses.fields(LoadParams)}
    names |= {f'terrain.{k}' for k in _TERRAIN_KEYS}
    return frozenset(names)


#: The walker's nodes (their names as they run), whose sections of a parameter file are checked.
WALKER_NODES = ('mpc_controller', 'planner', 'mock_hardware', 'recorder', 'can_driver', 'force_sensor',
                'slope_sensor')


@cache
def known_names(node: str = 'mpc_controller') -> frozenset[str]:
    """Every parameter the walker node ``node`` declares (rclpy's own included); empty for another node."""
    from walkassist_ros.nodes.governor import GOVERNOR_ROBOT_SPECS, GOVERNOR_SPECS

    names = set(_ROS_NAMES)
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
    elif node in ('can_driver', 'force_sensor', 'slope_sensor'):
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
        pattern = _pattern(section)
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


def _number_pair(path: Path, name: str, value: Any) -> tuple[float, float]:
    if (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        return float(value[0]), float(value[1])
    msg = f'{path}: {name} must be a list of two numbers [low, high], got {value!r}'
    raise ParameterError(msg)


def config_from_values(path: Path, values: Mapping[str, Any]) -> Config:
    """The library Config of the Config parameters in ``values`` (dotted names), relative files beside ``path``."""
    data: dict[str, Any] = {'robot': {}, 'guidance': {}, 'load': {}}
    terrain: dict[str, Any] = {}
    for name, value in values.items():
        section, _, key = name.partition('.')
        if name == 'mode':
            data['mode'] = value
        elif section in ('robot', 'guidance', 'load') and key:
            if name == 'guidance.tf_search':
                value = _number_pair(path, name, value)
            data[section][key] = value
        elif section == 'terrain' and key:
            terrain[key] = value
    if terrain:
        kind = terrain.get('kind', 'sigmoid')
        if kind == 'flat':
            terrain = {'kind': 'flat'}
        elif kind == 'table':
            terrain = {'kind': 'table', 'file': terrain.get('file', '')}
        else:
            base = {'kind': 'sigmoid', 'height': 0.3, 'steepness': 2.0, 'center': 3.0}
            terrain = {**base, **{k: v for k, v in terrain.items() if k != 'file'}}
        data['terrain'] = terrain
    from walkassist_ros.control.terrain import terrain_from_config

    try:
        config = config_from_mapping(data, base_dir=path.parent)
        terrain_from_config(config.terrain, config.base_dir)  # the table file, the kind
    except ParameterError as err:
        msg = f'{path}: {err}'
        raise ParameterError(msg) from None
    except (OSError, ValueError, TypeError) as err:
        msg = f'{path}: invalid terrain ({type(err).__name__}: {err})'
        raise ParameterError(msg) from None
    return config


def load_config(path: str | os.PathLike[str] | None = None, node: str = 'mpc_controller') -> Config:
    """The library Config that ``node`` would run with, from a ROS 2 parameter file (default: the package's).

    Sections are applied as ROS applies them (see :func:`node_parameters`); a
    parameter the walker's controller does not declare is refused by name.
    """
    path = Path(path) if path is not None else DEFAULT_CONFIG
    sections = parse_file(path)
    check_sections(path, sections)
    return config_from_values(path, node_parameters(sections, node))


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
