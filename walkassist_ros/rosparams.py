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

:func:`config_from_values` builds the library :class:`~walkassist_ros.control.params.Config`
from such parameters, every value checked against its bounds. Which parameters each walker
node declares, and so what a file may hold, is :mod:`walkassist_ros.session.paramfiles`.
Every failure is a ParameterError of one line naming the file.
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
    Config,
    GuidanceParams,
    LoadParams,
    ProgressParams,
    RobotParams,
    config_from_mapping,
)

__all__ = ['ROS_NAMES', 'config_from_values', 'config_names', 'node_parameters', 'parse_file', 'section_pattern']

#: Parameters every rclpy node has.
ROS_NAMES = frozenset({'use_sim_time', 'start_type_description_service'})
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


def section_pattern(section: str) -> re.Pattern[str]:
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
        if section_pattern(section).match(fqn):
            out.update(values)
    return out


def config_names() -> frozenset[str]:
    """The parameter names of the library Config: mode, robot.*, guidance.*, progress.*, terrain.*."""
    names = {'mode'}
    names |= {f'robot.{f.name}' for f in dataclasses.fields(RobotParams)}
    names |= {f'guidance.{f.name}' for f in dataclasses.fields(GuidanceParams)}
    names |= {f'progress.{f.name}' for f in dataclasses.fields(ProgressParams)}
    names |= {f'load.{f.name}' for f in dataclasses.fields(LoadParams)}
    names |= {f'terrain.{k}' for k in _TERRAIN_KEYS}
    return frozenset(names)


def _number_pair(path: Path, name: str, value: Any) -> tuple[float, float]:
    if (isinstance(value, list) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        return float(value[0]), float(value[1])
    msg = f'{path}: {name} must be a list of two numbers [low, high], got {value!r}'
    raise ParameterError(msg)


def config_from_values(path: Path, values: Mapping[str, Any]) -> Config:
    """The library Config of the Config parameters in ``values`` (dotted names), relative files beside ``path``."""
    data: dict[str, Any] = {'robot': {}, 'guidance': {}, 'progress': {}, 'load': {}}
    terrain: dict[str, Any] = {}
    for name, value in values.items():
        section, _, key = name.partition('.')
        if name == 'mode':
            data['mode'] = value
        elif section in ('robot', 'guidance', 'progress', 'load') and key:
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
