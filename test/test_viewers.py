"""rviz/walker.rviz and foxglove/walker.json show the walker's own topics, frames and message fields."""

from __future__ import annotations

import importlib
import json
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
#: The graph's topics in the default namespace (nodes/topics.py) and their types; robot_description and /tf
#: come from robot_state_publisher and mpc_controller.
TOPICS = {
    '/wheel_states': 'sensor_msgs/msg/JointState', '/wheel_torque_cmd': 'sensor_msgs/msg/JointState',
    '/user_force': 'geometry_msgs/msg/WrenchStamped', '/imu': 'sensor_msgs/msg/Imu',
    '/goal_pose': 'geometry_msgs/msg/PoseStamped', '/waypoints': 'nav_msgs/msg/Path', '/odom': 'nav_msgs/msg/Odometry',
    '/plan': 'nav_msgs/msg/Path', '/guidance_status': 'diagnostic_msgs/msg/DiagnosticStatus',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray', '/ground_truth': 'nav_msgs/msg/Odometry',
    '/initialpose': 'geometry_msgs/msg/PoseWithCovarianceStamped', '/robot_description': 'std_msgs/msg/String',
    '/clicked_point': 'geometry_msgs/msg/PointStamped',
}
#: Durability of the publishers (topics.py: LATCHED_QOS for waypoints; robot_state_publisher latches its URDF).
TRANSIENT_LOCAL = {'/waypoints', '/robot_description'}


def _walk(node: Any) -> Any:
    if isinstance(node, dict):
        yield node
        for v in node.values():
            yield from _walk(v)
    elif isinstance(node, list):
        for v in node:
            yield from _walk(v)


def test_rviz_shows_the_walker_in_odom_with_goal_and_pose_tools() -> None:
    """Fixed frame odom; model, TF, odom, plan, waypoints; every topic exists with a matching durability."""
    cfg = yaml.safe_load((ROOT / 'rviz' / 'walker.rviz').read_text(encoding='utf-8'))
    manager = cfg['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == 'odom'
    classes = {d['Class'] for d in manager['Displays']}
    assert {'rviz_default_plugins/RobotModel', 'rviz_default_plugins/TF', 'rviz_default_plugins/Odometry',
            'rviz_default_plugins/Path'} <= classes
    topics = []
    for node in _walk(cfg):
        for key in ('Topic', 'Description Topic'):
            if isinstance(node.get(key), dict):
                q = node[key]
                topics.append(q['Value'])
                assert q['Reliability Policy'] == 'Reliable'
                want = 'Transient Local' if q['Value'] in TRANSIENT_LOCAL else 'Volatile'
                assert q['Durability Policy'] == want, q['Value']
    assert set(topics) <= set(TOPICS), set(topics) - set(TOPICS)
    assert {'/odom', '/plan', '/waypoints', '/robot_description', '/goal_pose'} <= set(topics)
    tools = {t['Class']: t for t in manager['Tools']}
    assert tools['rviz_default_plugins/SetGoal']['Topic']['Value'] == '/goal_pose'
    assert tools['rviz_default_plugins/SetInitialPose']['Topic']['Value'] == '/initialpose'


def _message_class(type_name: str) -> Any:
    package, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def _check_path(path: str) -> None:
    """A Foxglove message path ``/topic.field.sub[i]``: the topic exists and each field is in its type."""
    topic, *fields = path.split('.')
    assert topic in TOPICS, topic
    cls = _message_class(TOPICS[topic])
    for field in fields:
        name = re.sub(r'\[.*$', '', field)
        types = cls.get_fields_and_field_types()
        assert name in types, f'{path}: {cls.__name__} has no field {name}'
        kind = re.sub(r'^sequence<(.*?)(, \d+)?>$', r'\1', types[name])
        if '/' in kind:
            cls = _message_class(kind.replace('/', '/msg/', 1))


def test_foxglove_layout_panels_name_existing_topics_and_fields() -> None:
    """Every panel is laid out; 3D, plots of torques and speeds, gains, diagnostics; every path exists."""
    pytest.importorskip('sensor_msgs.msg')
    layout = json.loads((ROOT / 'foxglove' / 'walker.json').read_text(encoding='utf-8'))
    panels = layout['configById']
    laid_out = set(re.findall(r'"([A-Za-z0-9]+![A-Za-z0-9_]+)"', json.dumps(layout['layout'])))
    assert laid_out == set(panels)
    kinds = {p.split('!')[0] for p in panels}
    assert {'3D', 'Plot', 'RawMessages', 'DiagnosticSummary'} <= kinds
    paths = [p['value'] for cfg in panels.values() for p in cfg.get('paths', [])]
    assert any(p.startswith('/wheel_torque_cmd.effort') for p in paths)
    for path in paths:
        _check_path(path)
    for cfg in panels.values():
        for topic in cfg.get('topics', {}):
            assert topic in TOPICS, topic
        for key in ('topicPath', 'topicToRender'):
            if key in cfg:
                _check_path(cfg[key])
    assert panels['DiagnosticSummary!walker']['topicToRender'] == '/diagnostics'
    assert panels['RawMessages!gains']['topicPath'] == '/guidance_status.values'  # K_r, K_l, p, ...
    assert panels['3D!walker']['publish']['poseTopic'] == '/goal_pose'
