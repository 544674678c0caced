"""Tests of walkassist_ros.bag.msgdefs: ament lookup, ros2msg text, RIHS01 hashes."""

from __future__ import annotations

import pytest

from walkassist_ros.bag import BagError, message_definition, normalize_type, type_hash


def test_definition_parses_in_rosbags() -> None:
    """The msg parser of ``rosbags`` accepts the full text and finds every dependency."""
    from rosbags.typesys import get_types_from_msg

    types = get_types_from_msg(message_definition('nav_msgs/msg/Odometry'), 'nav_msgs/msg/Odometry')
    assert {'nav_msgs/msg/Odometry', 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time',
            'geometry_msgs/msg/TwistWithCovariance', 'geometry_msgs/msg/Vector3'} <= set(types)


def test_names_and_hashes() -> None:
    """pkg/Type normalises to pkg/msg/Type; hashes come from the .json files."""
    assert normalize_type('sensor_msgs/Imu') == 'sensor_msgs/msg/Imu'
    assert type_hash('sensor_msgs/msg/JointState').startswith('RIHS01_')
    with pytest.raises(BagError, match='not a message type name'):
        normalize_type('Imu')
