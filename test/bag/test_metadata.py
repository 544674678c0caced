"""Tests of walkassist_ros.bag.metadata: version-9 YAML in yaml-cpp's style that parses back."""

from __future__ import annotations

import pytest
import yaml

from walkassist_ros.bag import ReaderError
from walkassist_ros.bag.metadata import BagMetadata, TopicInfo, dump_metadata, parse_metadata, qos_dicts, qos_string


def test_round_trip() -> None:
    """dump_metadata then parse_metadata gives the same metadata."""
    qos = qos_dicts([{'history': 'keep_last', 'depth': 10, 'reliability': 'reliable', 'durability': 'volatile'}])
    meta = BagMetadata(starting_time_ns=5, duration_ns=7, message_count=3,
                       topics=[TopicInfo('/a', 'std_msgs/msg/String', offered_qos_profiles=qos, message_count=3)],
                       relative_file_paths=['b_0.mcap'],
                       files=[{'path': 'b_0.mcap', 'starting_time_ns': 5, 'duration_ns': 7, 'message_count': 3}],
                       custom_data={'note': 'a: tricky "value"'})
    text = dump_metadata(meta)
    assert text.startswith('rosbag2_bagfile_information:\n  version: 9\n')
    assert parse_metadata(text) == meta


def test_channel_qos_string_is_yaml_list() -> None:
    """The channel's offered_qos_profiles string is the YAML list, infinite durations as rosbag2 writes them."""
    text = qos_string([{'history': 'unknown', 'deadline': 9223372036854775807}])
    assert text.startswith('- history: unknown\n  depth: 0\n')
    assert yaml.safe_load(text)[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert qos_string([]) == '[]'


def test_not_metadata_is_refused() -> None:
    """Text that is not rosbag2 metadata is a ReaderError naming the source."""
    with pytest.raises(ReaderError, match='x.yaml: not rosbag2 metadata'):
        parse_metadata('a: 1', 'x.yaml')
