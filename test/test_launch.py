"""The launch files name only what exists: executables, installed files, node parameters, launch arguments.

launch and launch_ros are not on PyPI (they come with ROS 2), so the files are read, not run:
every ``Node(package=..., executable=...)`` of this package is a console script of setup.py and of
another package an exec_depend of package.xml; every ``PathJoinSubstitution([FindPackageShare(...),
...])`` of this package is a file that setup.py's data_files install; every parameter given to a
node in a dict is one that node declares (with the declared type, for constants); every
``DeclareLaunchArgument`` has a default and every ``LaunchConfiguration`` is declared; an included
launch file gets only arguments it declares.
"""

from __future__ import annotations

import ast
import os
import runpy
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'walkassist_ros'
LAUNCH_FILES = sorted((ROOT / 'launch').glob('*.launch.py'))
#: Parameters of robot_state_publisher (jazzy; its README), the one foreign node the launch files start.
FOREIGN_PARAMETERS = {('robot_state_publisher', 'robot_state_publisher'): {
    'robot_description', 'frame_prefix', 'publish_frequency', 'ignore_timestamp', 'use_sim_time'}}


def _setup_kwargs() -> dict[str, Any]:
    """The keyword arguments setup.py gives setuptools.setup (run with setup() captured, in the package root)."""
    import setuptools

    captured: dict[str, Any] = {}
    real = setuptools.setup
    cwd = os.getcwd()
    try:
        setuptools.setup = lambda **kw: captured.update(kw)  # type: ignore[assignment]
        os.chdir(ROOT)
        runpy.run_path(str(ROOT / 'setup.py'), run_name='__main__')
    finally:
        setuptools.setup = real  # type: ignore[assignment]
        os.chdir(cwd)
    return captured


@pytest.fixture(scope='module')
def setup_kwargs() -> dict[str, Any]:
    return _setup_kwargs()


def _installed(kwargs: dict[str, Any]) -> set[str]:
    return {f'{dest}/{Path(src).name}' for dest, srcs in kwargs['data_files'] for src in srcs}


def _console_scripts(kwargs: dict[str, Any]) -> set[str]:
    return {entry.split('=')[0].strip() for entry in kwargs['entry_points']['console_scripts']}


@dataclass
class _Launch:
    """What one launch file names, read from its syntax tree."""

    path: Path
    nodes: list[dict[str, Any]] = field(default_factory=list)
    files: list[tuple[str, str]] = field(default_factory=list)  # (package, relative path)
    declared: dict[str, ast.Call] = field(default_factory=dict)
    used: set[str] = field(default_factory=set)
    includes: list[tuple[tuple[str, str], set[str]]] = field(default_factory=list)


def _name(call: ast.Call) -> str:
    f = call.func
    return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ''


def _read(path: Path) -> _Launch:
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    consts: dict[str, Any] = {}
    shares: dict[str, str] = {}  # variable -> package of FindPackageShare(...)
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            target = node.targets[0].id
            if isinstance(node.value, ast.Constant):
                consts[target] = node.value.value
            elif isinstance(node.value, ast.Call) and _name(node.value) == 'FindPackageShare':
                shares[target] = node.value.args[0]  # type: ignore[assignment]

    def value(expr: ast.AST) -> Any:
        if isinstance(expr, ast.Constant):
            return expr.value
        if isinstance(expr, ast.Name) and expr.id in consts:
            return consts[expr.id]
        return None

    for var, arg in list(shares.items()):
        shares[var] = value(arg)  # type: ignore[arg-type]
    out = _Launch(path)

    def file_of(expr: ast.AST) -> tuple[str, str] | None:
        """(package, 'a/b') of PathJoinSubstitution([FindPackageShare(pkg), 'a', 'b']), else None."""
        if not (isinstance(expr, ast.Call) and _name(expr) == 'PathJoinSubstitution' and expr.args
                and isinstance(expr.args[0], ast.List) and expr.args[0].elts):
            return None
        head, *rest = expr.args[0].elts
        if isinstance(head, ast.Name) and head.id in shares:
            package = shares[head.id]
        elif isinstance(head, ast.Call) and _name(head) == 'FindPackageShare':
            package = value(head.args[0])
        else:
            return None
        parts = [value(e) for e in rest]
        assert all(isinstance(p, str) for p in parts), f'{path.name}: a path part is not a constant'
        return str(package), '/'.join(parts)

    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        kind = _name(node)
        found = file_of(node)
        if found is not None:
            out.files.append(found)
        keywords = {k.arg: k.value for k in node.keywords if k.arg}
        if kind == 'Node':
            params: dict[str, Any] = {}
            for item in getattr(keywords.get('parameters'), 'elts', []):
                if isinstance(item, ast.Dict):
                    for k, v in zip(item.keys, item.values):
                        assert isinstance(k, ast.Constant), f'{path.name}: a parameter name is not a constant'
                        params[k.value] = v
            out.nodes.append({'package': value(keywords['package']), 'executable': value(keywords['executable']),
                              'parameters': params, 'line': node.lineno})
        elif kind == 'DeclareLaunchArgument':
            out.declared[value(node.args[0])] = node
        elif kind in ('LaunchConfiguration', 'LaunchConfigurationEquals', 'LaunchConfigurationNotEquals'):
            name = value(node.args[0])
            assert isinstance(name, str), f'{path.name}:{node.lineno}: launch configuration name is not a constant'
            out.used.add(name)
        elif kind == 'IncludeLaunchDescription':
            source = node.args[0]
            included = file_of(source.args[0]) if isinstance(source, ast.Call) and source.args else None
            assert included is not None, f'{path.name}:{node.lineno}: include of an unknown file'
            args = keywords.get('launch_arguments')
            mapping = args.func.value if isinstance(args, ast.Call) and isinstance(args.func, ast.Attribute) else None
            assert isinstance(mapping, ast.Dict), f'{path.name}:{node.lineno}: launch_arguments is not a dict literal'
            out.includes.append((included, {value(k) for k in mapping.keys}))
    return out


@pytest.fixture(scope='module', params=[p.name for p in LAUNCH_FILES])
def launch(request: pytest.FixtureRequest) -> _Launch:
    return _read(ROOT / 'launch' / request.param)


def test_both_launch_files_exist_and_are_installed(setup_kwargs: dict[str, Any]) -> None:
    """walker.launch.py and mock.launch.py exist and setup.py installs them to share/walkassist_ros/launch."""
    assert {p.name for p in LAUNCH_FILES} >= {'walker.launch.py', 'mock.launch.py'}
    installed = _installed(setup_kwargs)
    for path in LAUNCH_FILES:
        assert f'share/{PACKAGE}/launch/{path.name}' in installed


def test_every_executable_exists(launch: _Launch, setup_kwargs: dict[str, Any]) -> None:
    """Nodes of this package are console scripts of setup.py; other packages are exec_depends of package.xml."""
    scripts = _console_scripts(setup_kwargs)
    depends = {e.text for e in ET.parse(ROOT / 'package.xml').getroot().iter('exec_depend')}
    if launch.path.name == 'walker.launch.py':
        assert {n['executable'] for n in launch.nodes} >= {'wheel_drives', 'force_sensor', 'slope_sensor', 'planner',
                                                           'mpc_controller', 'mock_hardware', 'recorder',
                                                           'robot_state_publisher'}
    for node in launch.nodes:
        if node['package'] == PACKAGE:
            assert node['executable'] in scripts, f'{launch.path.name}:{node["line"]}: no console script ' \
                                                  f'{node["executable"]!r}'
        else:
            assert node['package'] in depends, f'{node["package"]} is not an exec_depend of package.xml'


def test_every_file_named_is_installed(launch: _Launch, setup_kwargs: dict[str, Any]) -> None:
    """Every share/walkassist_ros file the launch file names is installed by setup.py and exists in the tree."""
    installed = _installed(setup_kwargs)
    ours = [rel for package, rel in launch.files if package == PACKAGE]
    assert ours, f'{launch.path.name} names no file of the package'
    for rel in ours:
        assert f'share/{PACKAGE}/{rel}' in installed, f'{launch.path.name}: {rel} is not installed'
        assert (ROOT / rel).is_file()


def test_every_argument_has_a_default_and_every_configuration_is_declared(launch: _Launch) -> None:
    """Each DeclareLaunchArgument has a default_value (a plain ``ros2 launch`` works); none is used undeclared."""
    assert launch.declared
    for name, call in launch.declared.items():
        defaults = [k for k in call.keywords if k.arg == 'default_value']
        assert defaults, f'{launch.path.name}: argument {name} has no default_value'
        assert not (isinstance(defaults[0].value, ast.Constant) and defaults[0].value.value is None)
        assert any(k.arg == 'description' for k in call.keywords), f'argument {name} has no description'
    assert launch.used <= set(launch.declared), launch.used - set(launch.declared)


def test_included_launch_files_get_only_arguments_they_declare(launch: _Launch) -> None:
    """mock.launch.py passes walker.launch.py only arguments walker.launch.py declares, and all of its own."""
    for (package, rel), passed in launch.includes:
        assert package == PACKAGE
        included = _read(ROOT / rel)
        assert passed <= set(included.declared), passed - set(included.declared)
        assert set(launch.declared) <= passed


@pytest.fixture(scope='module')
def declared_parameters(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, dict[str, Any]]]:
    """Parameters (name -> value) each node of the package declares, from the nodes themselves."""
    rclpy = pytest.importorskip('rclpy')
    import importlib

    from walkassist_ros.nodes.bringup import NODES

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    out: dict[str, dict[str, Any]] = {}
    cwd = os.getcwd()
    os.chdir(tmp_path_factory.mktemp('launch_nodes'))  # the recorder opens its bag in the working directory
    try:
        for name, (module, cls_name) in NODES.items():
            cls = getattr(importlib.import_module(module), cls_name)
            kwargs: dict[str, Any] = {'context': ctx}
            if name in ('mpc_controller',):
                kwargs['parameter_overrides'] = [rclpy.parameter.Parameter('pose_file', value='')]
            if name == 'mock_hardware':
                kwargs['parameter_overrides'] = [rclpy.parameter.Parameter('autostart', value=False)]
            node = cls(**kwargs)
            try:
                out[name] = {p: node.get_parameter(p).value for p in node._parameters}
            finally:
                node.destroy_node()
        yield out
    finally:
        os.chdir(cwd)
        rclpy.shutdown(context=ctx)


def test_every_node_parameter_is_declared_by_its_node(launch: _Launch,
                                                      declared_parameters: dict[str, dict[str, Any]]) -> None:
    """A parameter set in a launch dict is one the node declares (ROS ignores others), constants of its type."""
    for node in launch.nodes:
        key = (node['package'], node['executable'])
        if node['package'] == PACKAGE:
            known = declared_parameters[node['executable']]
        else:
            known = dict.fromkeys(FOREIGN_PARAMETERS[key])
        for name, expr in node['parameters'].items():
            assert name in known, f'{launch.path.name}:{node["line"]}: {node["executable"]} has no parameter {name!r}'
            if isinstance(expr, ast.Constant) and known[name] is not None:
                assert type(expr.value) is type(known[name]), f'{name}: {expr.value!r} is not a ' \
                                                               f'{type(known[name]).__name__}'
