"""bringup: a chosen set of the walker's nodes in one process, for machines without ``ros2 launch``.

``ros2 run walkassist_ros bringup --nodes planner,mpc_controller,mock_hardware
[--executor multi|single|events] --ros-args --params-file config/walkassist.yaml [-p ...]``

Every node gets the same ROS arguments (the parameter file's ``/**`` section reaches them
all). The nodes spin on one executor, a MultiThreadedExecutor by default (the controller
keeps its sensor and guidance callbacks in separate callback groups); ``--executor single``
or ``events`` choose rclpy's SingleThreadedExecutor or the experimental EventsExecutor,
which have a much lower latency in Python (docs/nodes.md gives the measured numbers).

With ``mock_hardware`` in the set and its parameter ``interface: devices``, the driver
nodes (wheel_drives, force_sensor, slope_sensor) are handed the mock's in-process devices.
Ctrl-C stops all nodes cleanly.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.spin import make_executor, spin_nodes

__all__ = ['DEFAULT_NODES', 'NODES', 'build_nodes', 'main', 'parse_args']

#: Node name -> (module, class) of every node bringup can start, in start order.
NODES: dict[str, tuple[str, str]] = {
    'mock_hardware': ('walkassist_ros.nodes.mock_hardware', 'MockHardware'),
    'wheel_drives': ('walkassist_ros.nodes.wheel_drives', 'WheelDrives'),
    'force_sensor': ('walkassist_ros.nodes.force_sensor', 'ForceSensor'),
    'slope_sensor': ('walkassist_ros.nodes.slope_sensor', 'SlopeSensor'),
    'planner': ('walkassist_ros.nodes.planner', 'Planner'),
    'mpc_controller': ('walkassist_ros.nodes.mpc_controller', 'MpcController'),
    'recorder': ('walkassist_ros.nodes.recorder', 'Recorder'),
}
DEFAULT_NODES = ('mock_hardware', 'planner', 'mpc_controller')
_DEVICE_OF = {'wheel_drives': 'wheel_drive', 'force_sensor': 'force_source', 'slope_sensor': 'imu_source'}


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """Parse the non-ROS arguments: --nodes (comma-separated) and --executor."""
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.splitlines()[0])
    parser.add_argument('--nodes', default=','.join(DEFAULT_NODES),
                        help=f'comma-separated, from: {", ".join(NODES)} (default: %(default)s)')
    parser.add_argument('--executor', choices=('multi', 'single', 'events'), default='multi')
    args = parser.parse_args(list(argv))
    names = [n.strip() for n in args.nodes.split(',') if n.strip()]
    unknown = [n for n in names if n not in NODES]
    if unknown or not names:
        parser.error(f'unknown node(s) {unknown or "(none given)"}; choose from {", ".join(NODES)}')
    if len(set(names)) != len(names):
        parser.error(f'a node is named twice in --nodes {args.nodes}')
    args.nodes = [n for n in NODES if n in names]  # start order: mock first, controller last
    return args


def build_nodes(names: Sequence[str], context: rclpy.context.Context | None = None,
                **node_kwargs: Any) -> list[Node]:
    """Construct the named nodes (on ``context``); drivers get the mock's devices when it serves them."""
    nodes: list[Node] = []
    mock: Any = None
    try:
        for name in names:
            module, cls_name = NODES[name]
            cls = getattr(importlib.import_module(module), cls_name)
            kwargs = dict(node_kwargs)
            if context is not None:
                kwargs['context'] = context
            device = None
            if mock is not None and name in _DEVICE_OF:
                try:
                    device = getattr(mock, _DEVICE_OF[name])()
                except RuntimeError:
                    device = None  # the mock serves topics, not devices
            node = cls(device, **kwargs) if device is not None else cls(**kwargs)
            if name == 'mock_hardware':
                mock = node
            nodes.append(node)
    except Exception:
        for node in nodes:
            node.destroy_node()
        raise
    return nodes


def main(args: Sequence[str] | None = None) -> int:
    """Entry point: start the chosen nodes on one executor until Ctrl-C."""
    import sys

    argv = list(sys.argv if args is None else args)
    ours = parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    try:
        nodes = build_nodes(ours.nodes)
    except ParameterError as err:
        rclpy.logging.get_logger('bringup').error(f'cannot start: {err}')
        rclpy.try_shutdown()
        return 2
    log = rclpy.logging.get_logger('bringup')
    log.info(f'running {", ".join(ours.nodes)} on the {ours.executor} executor')
    return spin_nodes(nodes, make_executor(ours.executor, rclpy.get_default_context()))


if __name__ == '__main__':
    raise SystemExit(main())
