"""The replayed controller's parameters: the package defaults, what the bag recorded, the given YAML.

Later entries override earlier ones: the library Config of ``config/walkassist.yaml`` and the
node's defaults; the parameters the recorded controller declared (``/parameter_events`` in the
bag, if recorded); the initial pose from the first recorded odom (if the bag has no recorded
parameters); the YAML given (``--params``, a ROS 2 parameter file read by rcl's parser).
Parameter changes recorded during the session are applied at their log time, except for names
the YAML sets. A bag whose recorded controller declared no ``load.*`` (one from before the load
estimate, docs/load.md) replays with ``load.enabled`` false, as it ran.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from walkassist_ros.bag.reader import Reader
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import load_config
from walkassist_ros.rosparams import config_from_values, config_names, node_parameters, parse_file
from walkassist_ros.session.paramfiles import check_sections
from walkassist_ros.session.replay.errors import ReplayError


def controller_specs() -> dict[str, Any]:
    """The controller's parameter specs by name (the library Config's and the node's own)."""
    from walkassist_ros.nodes.mpc_controller import NODE_SPECS
    from walkassist_ros.nodes.params import config_param_specs

    return {s.name: s for s in (*config_param_specs(), *NODE_SPECS)}


def coerce(spec: Any, value: Any) -> Any:
    """``value`` in the type of ``spec``'s default (an int for a float, lists of floats)."""
    if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(spec.default, (list, tuple)) and isinstance(value, (list, tuple)):
        if spec.default and all(isinstance(v, float) for v in spec.default):
            return [float(v) for v in value]
        return list(value)
    return value


def yaml_parameters(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parameters of mpc_controller in a ROS 2 parameter file, read by ROS's own parser and applied as ROS does.

    Every section that matches ``/mpc_controller`` (``/**``, ``mpc_controller``, ...) in file
    order, a later one overriding an earlier one (walkassist_ros.rosparams). A parameter no
    walker node declares is refused by name (ParameterError); a file without parameters for
    mpc_controller is a ReplayError.
    """
    path = Path(path)
    sections = parse_file(path)
    check_sections(path, sections)
    values = node_parameters(sections, 'mpc_controller')
    if not values:
        msg = f'{path}: no parameters for mpc_controller (no section /**, mpc_controller or a wildcard matching it)'
        raise ReplayError(msg)
    return values


def check_values(path: Path, values: Mapping[str, Any], specs: Mapping[str, Any]) -> None:
    """The file's values against the controller's parameter types and ranges and the library's checks.

    Raises ParameterError naming ``path`` (the controller would refuse the value without naming the file).
    """
    for name, value in values.items():
        spec = specs[name]
        default = spec.default
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = number
        elif isinstance(default, str):
            ok = isinstance(value, str)
        else:
            ok = isinstance(value, list)
        if not ok:
            msg = f'{path}: {name} must be of the type of its default {default!r}, got {value!r}'
            raise ParameterError(msg)
        low = -math.inf if spec.low is None else spec.low
        high = math.inf if spec.high is None else spec.high
        if number and not low <= value <= high:
            unit = f' {spec.unit}' if spec.unit else ''
            msg = f'{path}: {name} must lie in [{low:g}, {high:g}]{unit}, got {value!r}'
            raise ParameterError(msg)
    config_from_values(path, {k: v for k, v in values.items() if k in config_names()})


def python_value(value: Any) -> Any:
    """A ParameterValue message as a Python value (lists for arrays)."""
    from rclpy.parameter import parameter_value_to_python

    v = parameter_value_to_python(value)
    return list(v) if hasattr(v, '__len__') and not isinstance(v, str) else v


@dataclass
class ReplayParams:
    """The parameters of a replay: values, where they came from, recorded changes."""
    values: dict[str, Any]
    sources: list[str]
    #: (log time ns, name, value) of parameter changes recorded during the session.
    changes: list[tuple[int, str, Any]]
    #: The recorded mock_hardware's ``interface`` parameter (None: no mock in /parameter_events).
    mock_interface: str | None = None


def read_parameters(reader: Reader, found: Mapping[str, str], ns: str,
                    params: str | os.PathLike[str] | None) -> ReplayParams:
    """The controller's parameters for the replay of ``reader``'s session (see the module docstring)."""
    from walkassist_ros.nodes.params import config_param_specs

    specs = controller_specs()
    values: dict[str, Any] = {name: spec.default for name, spec in specs.items()}
    for spec in config_param_specs(load_config()):
        values[spec.name] = spec.default
    sources = ['config/walkassist.yaml and node defaults']
    changes: list[tuple[int, str, Any]] = []
    recorded = 0
    recorded_names: set[str] = set()
    mock_interface: str | None = None
    topic = found.get('/parameter_events')
    node_name = f'{ns}/mpc_controller'
    if topic is not None:
        for m in reader.messages([topic]):
            ev = reader.deserialize(m)
            if ev.node == f'{ns}/mock_hardware':
                for p in ev.new_parameters:
                    if p.name == 'interface':
                        mock_interface = str(python_value(p.value))
            if ev.node != node_name:
                continue
            for p in ev.new_parameters:
                if p.name in specs:
                    values[p.name] = coerce(specs[p.name], python_value(p.value))
                    recorded += 1
                    recorded_names.add(p.name)
            for p in ev.changed_parameters:
                if p.name in specs:
                    changes.append((m.log_time_ns, p.name, coerce(specs[p.name], python_value(p.value))))
        if recorded:
            sources.append(f'{recorded} recorded ({topic} of {node_name})')
        if recorded and 'load.enabled' in values and 'load.enabled' not in recorded_names:
            # a controller from before the load estimate (it declared no load.*): replay it as it ran
            values['load.enabled'] = False
            sources.append('load.enabled false (the recorded controller had no load estimate)')
    if not recorded and 'odom' in found:
        first = next(iter(reader.messages([found['odom']])), None)
        if first is not None:
            o = reader.deserialize(first)
            p, q = o.pose.pose.position, o.pose.pose.orientation
            values['initial_pose.x'], values['initial_pose.y'] = float(p.x), float(p.y)
            values['initial_pose.theta'] = math.atan2(2.0 * (q.w * q.z + q.x * q.y),
                                                      1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            sources.append('initial pose from the first recorded odom')
    if params is not None:
        given = yaml_parameters(params)
        known = {k: v for k, v in given.items() if k in specs}
        check_values(Path(params), known, specs)
        if not known:
            msg = f'{params}: none of its parameters is a parameter of mpc_controller'
            raise ReplayError(msg)
        for name, value in known.items():
            values[name] = coerce(specs[name], value)
        changes = [c for c in changes if c[1] not in known]
        sources.append(f'{len(known)} from {params}')
    return ReplayParams(values, sources, changes, mock_interface)
