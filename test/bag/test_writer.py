"""Tests of walkassist_ros.bag.writer: bags that independent readers accept."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from bag_samples import WALKER_TYPES, make_message

from walkassist_ros.bag import Writer, WriterError
from walkassist_ros.bag.msgdefs import type_hash


def _rclpy_equal(a: object, b: object) -> bool:
    from rclpy.serialization import serialize_message

    return bytes(serialize_message(a)) == bytes(serialize_message(b))


def test_every_message_decodes_in_rosbags(walker_bag: Callable[..., Path]) -> None:
    """The AnyReader of ``rosbags`` reads every message with the definitions stored in the bag."""
    from rosbags.highlevel import AnyReader

    path = walker_bag(n=6)
    with AnyReader([path]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == dict(WALKER_TYPES)
        counts: dict[str, int] = {}
        for connection, timestamp, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            assert msg is not None
            assert timestamp >= 1_700_000_000_000_000_000
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
        assert counts == {topic: 6 for topic, _ in WALKER_TYPES}
        assert all(c.digest == type_hash(c.msgtype) for c in reader.connections)


def test_rosbags_values_match_rclpy(walker_bag: Callable[..., Path]) -> None:
    """Values decoded by rosbags equal the rclpy messages written."""
    from rosbags.highlevel import AnyReader

    path = walker_bag(n=3)
    with AnyReader([path]) as reader:
        seen = {}
        for connection, _, raw in reader.messages():
            seen.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    js = seen['/wheel_states'][1]
    assert list(js.name) == ['wheel_right', 'wheel_left']
    assert list(js.position) == pytest.approx([0.1, -0.1])
    assert seen['/user_force'][2].wrench.force.x == 12.0
    assert seen['/odom'][0].child_frame_id == 'base_link'
    assert len(seen['/waypoints'][2].poses) == 2
    assert seen['/diagnostics'][2].status[1].name == 'mpc_controller: guidance'
    assert seen['/clock'][1].clock.sec == 1


def test_every_message_decodes_in_mcap_ros2(walker_bag: Callable[..., Path]) -> None:
    """mcap-ros2-support decodes every message from the ros2msg schemas."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = walker_bag(n=4)
    with (path / 'session_0.mcap').open('rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()], validate_crcs=True)
        counts: dict[str, int] = {}
        last: dict[str, object] = {}
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == 'ros2msg'
            assert channel.message_encoding == 'cdr'
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            last[channel.topic] = decoded
    assert counts == {topic: 4 for topic, _ in WALKER_TYPES}
    assert list(last['/wheel_states'].effort) == [0.5, -0.5]  # type: ignore[attr-defined]
    assert last['/imu'].orientation_covariance[0] == -1.0  # type: ignore[attr-defined]


def test_mcap_layout_is_rosbag2s(walker_bag: Callable[..., Path]) -> None:
    """Profile ros2, ros2msg schemas with dependencies, channel metadata and the rosbag2 record."""
    from mcap.reader import make_reader

    path = walker_bag(n=2)
    with (path / 'session_0.mcap').open('rb') as fh:
        reader = make_reader(fh, validate_crcs=True)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == 'ros2'
    assert header.library.startswith('walkassist_ros')
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 2 * len(WALKER_TYPES)
    schemas = {s.name: s for s in summary.schemas.values()}
    js = schemas['sensor_msgs/msg/JointState'].data.decode()
    assert '\n' + '=' * 80 + '\nMSG: std_msgs/Header\n' in js
    assert '\nMSG: builtin_interfaces/Time\n' in js
    assert js.count('MSG: ') == 2
    odom = schemas['nav_msgs/msg/Odometry'].data.decode()
    assert all(f'MSG: {dep}\n' in odom for dep in ('geometry_msgs/PoseWithCovariance', 'geometry_msgs/Quaternion'))
    for channel in summary.channels.values():
        assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
        assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
    serialized = yaml.safe_load(metadata['rosbag2']['serialized_metadata'])
    assert serialized['version'] == 9
    assert serialized['message_count'] == 2 * len(WALKER_TYPES)


def test_metadata_yaml_is_version_9(walker_bag: Callable[..., Path]) -> None:
    """metadata.yaml has Jazzy's fields and rosbags' parser accepts it."""
    from rosbags.rosbag2 import Reader as RosbagsReader

    path = walker_bag(n=3)
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['relative_file_paths'] == ['session_0.mcap']
    assert info['files'][0]['message_count'] == info['message_count'] == 3 * len(WALKER_TYPES)
    assert info['duration']['nanoseconds'] == (3 * len(WALKER_TYPES) - 1) * 1_000_000
    topic = info['topics_with_message_count'][0]['topic_metadata']
    assert set(topic) == {'name', 'type', 'serialization_format', 'offered_qos_profiles', 'type_description_hash'}
    with RosbagsReader(path) as reader:
        assert reader.message_count == 3 * len(WALKER_TYPES)
        assert reader.duration == info['duration']['nanoseconds'] + 1


def test_qos_profiles_are_stored(tmp_path: Path) -> None:
    """Offered QoS profiles appear in metadata.yaml (list) and the channel (YAML string)."""
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability

    with Writer(tmp_path / 'q') as writer:
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        writer.add_topic('/waypoints', 'nav_msgs/Path', [latched])
        writer.write_message('/waypoints', make_message('nav_msgs/msg/Path', 3), 5)
    meta = yaml.safe_load((tmp_path / 'q' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    qos = meta['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles']
    assert qos[0]['durability'] == 'transient_local' and qos[0]['depth'] == 1
    with AnyReader([tmp_path / 'q']) as reader:
        profiles = reader.connections[0].ext.offered_qos_profiles
        assert profiles[0].durability == QosDurability.TRANSIENT_LOCAL


def test_padded_serialization_is_trimmed(tmp_path: Path) -> None:
    """The padded output of ``rclpy``'s serialize_message is cut to the exact CDR length that rosbags accepts."""
    from rclpy.serialization import serialize_message
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import JointState

    padded = bytes(serialize_message(JointState()))
    with Writer(tmp_path / 'p') as writer:
        writer.add_topic('/wheel_states', 'sensor_msgs/msg/JointState')
        writer.write('/wheel_states', 1, padded)
        writer.write('/wheel_states', 2, padded[:36])
        assert writer.trimmed == (1 if len(padded) > 36 else 0)
    with AnyReader([tmp_path / 'p']) as reader:
        raws = [raw for _, _, raw in reader.messages()]
        assert [len(r) for r in raws] == [36, 36]
        assert all(list(reader.deserialize(r, 'sensor_msgs/msg/JointState').name) == [] for r in raws)


def test_raw_data_is_stored_unchanged(tmp_path: Path) -> None:
    """Exact-length CDR is written byte for byte."""
    from rclpy.serialization import serialize_message

    from walkassist_ros.bag import Reader

    msg = make_message('nav_msgs/msg/Odometry', 1)
    data = bytes(serialize_message(msg))
    with Writer(tmp_path / 'u') as writer:
        writer.add_topic('/odom', 'nav_msgs/msg/Odometry')
        writer.write('/odom', 7, data)
    with Reader(tmp_path / 'u') as reader:
        assert [m.data for m in reader.messages()] == [data]


def test_existing_bag_is_not_overwritten(walker_bag: Callable[..., Path]) -> None:
    """An existing path is refused unless overwrite=True."""
    path = walker_bag(n=1)
    before = (path / 'session_0.mcap').read_bytes()
    with pytest.raises(WriterError, match='exists; pass overwrite=True'):
        Writer(path).open()
    assert (path / 'session_0.mcap').read_bytes() == before
    with Writer(path, overwrite=True) as writer:
        writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    assert (path / 'session_0.mcap').read_bytes() != before


def test_overwrite_refuses_a_directory_that_is_not_a_bag(tmp_path: Path) -> None:
    """overwrite=True never deletes files that are not bag files."""
    (tmp_path / 'notes.txt').write_text('keep me')
    with pytest.raises(WriterError, match='is not a bag directory'):
        Writer(tmp_path, overwrite=True).open()
    assert (tmp_path / 'notes.txt').read_text() == 'keep me'


def test_misuse_gives_writer_errors(tmp_path: Path) -> None:
    """Unknown topics and types, writing before open and after close are WriterErrors."""
    writer = Writer(tmp_path / 'm')
    with pytest.raises(WriterError, match='not open'):
        writer.write('/x', 0, b'')
    writer.open()
    with pytest.raises(WriterError, match="'nosuch_msgs' not found"):
        writer.add_topic('/x', 'nosuch_msgs/msg/Thing')
    with pytest.raises(WriterError, match='was not added'):
        writer.write('/x', 0, b'\x00\x01\x00\x00')
    writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    with pytest.raises(WriterError, match='already in the bag with type'):
        writer.add_topic('/clock', 'std_msgs/msg/String')
    writer.close()
    with pytest.raises(WriterError, match='closed'):
        writer.write('/clock', 0, b'')


def test_chunks_reach_the_disk_without_close(tmp_path: Path) -> None:
    """The periodic flush puts a chunk on disk within the flush interval while the bag stays open."""
    import time

    from walkassist_ros.bag.scan import scan_file

    writer = Writer(tmp_path / 'f', flush_interval=0.2).open()
    writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    for i in range(10):
        writer.write_message('/clock', make_message('rosgraph_msgs/msg/Clock', i), i)
    deadline = time.monotonic() + 5.0
    found = 0
    while time.monotonic() < deadline and found < 10:
        time.sleep(0.05)
        found = len(scan_file(tmp_path / 'f' / 'f_0.mcap').messages)
    assert found == 10
    writer.close()


@pytest.mark.parametrize('compression', ['zstd', 'lz4', ''])
def test_compressions_are_readable(walker_bag: Callable[..., Path], compression: str) -> None:
    """zstd, lz4 and uncompressed chunks all read back in rosbags."""
    from rosbags.highlevel import AnyReader

    path = walker_bag(n=2, compression=compression, chunk_size=512)
    with AnyReader([path]) as reader:
        assert sum(1 for _ in reader.messages()) == 2 * len(WALKER_TYPES)


@pytest.mark.parametrize(('compression', 'chunk_size', 'flush_interval'), [
    ('zstd', 1 << 20, math.inf), ('', 500, math.inf), ('zstd', 200, math.inf), ('lz4', 200, 3600.0)])
def test_batch_appender_writes_what_appenders_write(tmp_path: Path, compression: str, chunk_size: int,
                                                    flush_interval: float) -> None:
    """Messages of an instant written in one call give the bag that one appender call each gives, byte for byte."""
    topics = ['/clock', '/imu', '/clock', '/wheel_states']
    types = {'/clock': 'rosgraph_msgs/msg/Clock', '/imu': 'sensor_msgs/msg/Imu',
             '/wheel_states': 'sensor_msgs/msg/JointState'}
    instants = [(1_000_000 * k, [bytes([0, 1, 0, 0]) + bytes([k % 251, j]) * (3 + 17 * j) for j in range(4)])
                for k in range(200)]
    bags = []
    for way in ('each', 'batch'):
        path = tmp_path / way / 'bag'
        with Writer(path, compression=compression, chunk_size=chunk_size, flush_interval=flush_interval,
                    autoflush=False, trim=False) as writer:
            for name in dict.fromkeys(topics):
                writer.add_topic(name, types[name])
            if way == 'each':
                appenders = [writer.appender(name) for name in topics]
                for t, datas in instants:
                    for append, data in zip(appenders, datas):
                        append(t, data)
            else:
                append_all = writer.batch_appender(topics, locked=False)
                for t, datas in instants:
                    append_all(t, datas)
            counts = {name: topic.message_count for name, topic in writer.topics.items()}
        assert counts == {'/clock': 400, '/imu': 200, '/wheel_states': 200}
        bags.append(((path / 'bag_0.mcap').read_bytes(), (path / 'metadata.yaml').read_bytes()))
    assert bags[0] == bags[1]
    with Writer(tmp_path / 'misuse', trim=False) as writer:
        writer.add_topic('/clock', types['/clock'])
        append_all = writer.batch_appender(['/clock', '/clock'])
        with pytest.raises(WriterError, match='1 messages for 2 channels'):
            append_all(5, [b'\x00\x01\x00\x00'])
        with pytest.raises(WriterError, match='negative log time'):
            append_all(-1, [b'', b''])
    with pytest.raises(WriterError, match='closed'):
        append_all(5, [b'', b''])
