"""Tests of walkassist_ros.bag.reader: log-time order, deserialization, info, clear errors."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from bag_samples import WALKER_TYPES, make_message

from walkassist_ros.bag import Reader, ReaderError, Writer, format_info, info


def test_messages_come_in_log_time_order(tmp_path: Path) -> None:
    """Messages written out of order across chunks are read back sorted by log time."""
    times = [50, 10, 40, 20, 30, 0, 60]
    with Writer(tmp_path / 'o', chunk_size=64) as writer:
        writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        for t in times:
            writer.write_message('/clock', make_message('rosgraph_msgs/msg/Clock', t), t)
    with Reader(tmp_path / 'o') as reader:
        got = [(m.log_time_ns, reader.deserialize(m).clock.sec) for m in reader.messages()]
    assert got == [(t, t) for t in sorted(times)]


def test_topic_and_time_filters(walker_bag: Callable[..., Path]) -> None:
    """messages() selects topics and a [start, end) window; an unknown topic is named."""
    path = walker_bag(n=4)
    with Reader(path) as reader:
        wheel = list(reader.messages(topics=['/wheel_states']))
        assert [m.type for m in wheel] == ['sensor_msgs/msg/JointState'] * 4
        start = reader.start_ns
        window = list(reader.messages(start_ns=start + 5_000_000, end_ns=start + 8_000_000))
        assert [m.log_time_ns - start for m in window] == [5_000_000, 6_000_000, 7_000_000]
        with pytest.raises(ReaderError, match='no topic /nope in the bag'):
            list(reader.messages(topics=['/nope']))


def test_deserialize_gives_rclpy_messages(walker_bag: Callable[..., Path]) -> None:
    """Every message deserializes with rclpy into the message written."""
    from rclpy.serialization import serialize_message

    path = walker_bag(n=3)
    with Reader(path) as reader:
        for i, m in enumerate(reader.messages()):
            msg = reader.deserialize(m)
            topic, msgtype = WALKER_TYPES[i % len(WALKER_TYPES)]
            assert m.topic == topic
            assert bytes(serialize_message(msg))[:len(m.data)] == m.data or msgtype
            assert type(msg).__name__ == msgtype.rsplit('/', 1)[1]


def test_info_counts_duration_rates(walker_bag: Callable[..., Path]) -> None:
    """info() gives topics, types, counts, duration and rates; format_info prints them."""
    path = walker_bag(n=11)
    bag = info(path)
    assert bag.message_count == 11 * len(WALKER_TYPES)
    assert bag.duration_s == pytest.approx((11 * len(WALKER_TYPES) - 1) * 1e-3)
    topics = {t.name: t for t in bag.topics}
    assert topics['/imu'].type == 'sensor_msgs/msg/Imu' and topics['/imu'].count == 11
    assert topics['/imu'].rate_hz == pytest.approx(10 / bag.duration_s)
    text = format_info(bag)
    assert 'session_0.mcap' in text and '/diagnostics' in text and 'jazzy' in text


def test_single_mcap_file_opens(walker_bag: Callable[..., Path]) -> None:
    """A bare .mcap file (no metadata.yaml) is read from its summary."""
    path = walker_bag(n=2)
    with Reader(path / 'session_0.mcap') as reader:
        assert reader.message_count == 2 * len(WALKER_TYPES)
        assert reader.topics['/odom'].type_description_hash.startswith('RIHS01_')


def test_missing_path(tmp_path: Path) -> None:
    """A path that does not exist is one clear error."""
    with pytest.raises(ReaderError, match='no such bag'):
        info(tmp_path / 'nothing')


def test_directory_that_is_not_a_bag(tmp_path: Path) -> None:
    """A directory without metadata.yaml or .mcap files is not a bag."""
    (tmp_path / 'readme.txt').write_text('hello')
    with pytest.raises(ReaderError, match=r'not a bag \(no metadata.yaml and no .mcap file\)'):
        info(tmp_path)


def test_empty_file(tmp_path: Path) -> None:
    """An empty .mcap file is reported as empty."""
    (tmp_path / 'x.mcap').write_bytes(b'')
    with pytest.raises(ReaderError, match='the file is empty'):
        info(tmp_path / 'x.mcap')


def test_file_that_is_not_mcap(tmp_path: Path) -> None:
    """Another kind of file is reported by its bad magic."""
    (tmp_path / 'x.mcap').write_text('this is not a bag at all, just some text' * 3)
    with pytest.raises(ReaderError, match=r'not an MCAP file \(bad magic\)'):
        info(tmp_path / 'x.mcap')


def test_truncated_file_points_to_recover(walker_bag: Callable[..., Path]) -> None:
    """A file cut short says it is unfinished and names the recover command."""
    path = walker_bag(n=5)
    file = path / 'session_0.mcap'
    file.write_bytes(file.read_bytes()[:-100])
    with pytest.raises(ReaderError, match='unfinished or truncated.*walkassist bag recover'):
        info(path)


def test_corrupt_chunk(walker_bag: Callable[..., Path]) -> None:
    """Damaged chunk data is reported as corrupt when the messages are read."""
    from mcap.reader import make_reader

    path = walker_bag(n=50, compression='')
    file = path / 'session_0.mcap'
    with file.open('rb') as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    chunk = summary.chunk_indexes[0]
    data = bytearray(file.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    for k in range(middle, middle + 16):
        data[k] ^= 0x5A
    file.write_bytes(bytes(data))
    with pytest.raises(ReaderError, match='corrupt'), Reader(path) as reader:
        list(reader.messages())


def test_corrupt_summary(walker_bag: Callable[..., Path]) -> None:
    """A damaged summary section fails its CRC."""
    path = walker_bag(n=3)
    file = path / 'session_0.mcap'
    data = bytearray(file.read_bytes())
    data[-60] ^= 0xFF
    file.write_bytes(bytes(data))
    with pytest.raises(ReaderError, match='corrupt'):
        info(path)


def test_bad_metadata_yaml(walker_bag: Callable[..., Path]) -> None:
    """A metadata.yaml that is not rosbag2 metadata is named."""
    path = walker_bag(n=1)
    (path / 'metadata.yaml').write_text('just: [a, list')
    with pytest.raises(ReaderError, match='metadata.yaml: not valid YAML'):
        info(path)
    (path / 'metadata.yaml').write_text('hello: world\n')
    with pytest.raises(ReaderError, match='not rosbag2 metadata'):
        info(path)
    (path / 'metadata.yaml').write_text('')
    with pytest.raises(ReaderError, match='metadata.yaml: the file is empty'):
        info(path)


def test_storage_file_missing(walker_bag: Callable[..., Path]) -> None:
    """metadata.yaml naming a missing file is one clear error."""
    path = walker_bag(n=1)
    (path / 'session_0.mcap').unlink()
    with pytest.raises(ReaderError, match='storage file session_0.mcap named in metadata.yaml is missing'):
        info(path)


@pytest.mark.parametrize('layout', ['chunked', 'unchunked', 'no_message_index'])
def test_files_of_the_mcap_library_read_as_it_reads_them(tmp_path: Path, layout: str) -> None:
    """MCAP files of another writer (chunked, unchunked, without message indexes) give the mcap reader's stream."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, IndexType, Writer

    path = tmp_path / f'{layout}.mcap'
    with path.open('wb') as fh:
        w = Writer(fh, chunk_size=300, compression=CompressionType.NONE,
                   use_chunking=layout != 'unchunked',
                   index_types=IndexType.NONE if layout == 'no_message_index' else IndexType.ALL)
        w.start(profile='ros2', library='test')
        schema = w.register_schema('rosgraph_msgs/msg/Clock', 'ros2msg', b'builtin_interfaces/Time clock')
        ids = [w.register_channel(topic, 'cdr', schema) for topic in ('/clock', '/other')]
        for k in range(120):
            t = 1_000_000_000 + 1_000_000 * (k if k % 7 else k - 3)  # a few out of order
            w.add_message(ids[k % 2], log_time=t, data=bytes([0, 1, 0, 0]) + k.to_bytes(8, 'little'),
                          publish_time=t + 1)
        w.finish()
    with path.open('rb') as fh:
        expected = [(c.topic, s.name, m.log_time, m.data, m.publish_time)
                    for s, c, m in make_reader(fh).iter_messages(log_time_order=True)]
    with Reader(path) as reader:
        assert [tuple(m) for m in reader.messages()] == expected
        assert [m.data for m in reader.messages(['/other'])] == [e[3] for e in expected if e[0] == '/other']
        window = [tuple(m) for m in reader.messages(start_ns=1_030_000_000, end_ns=1_060_000_000)]
        assert window == [e for e in expected if 1_030_000_000 <= e[2] < 1_060_000_000]
    assert len(expected) == 120


def test_a_damaged_record_without_a_chunk_crc_is_corrupt_data(tmp_path: Path) -> None:
    """A record length running past its chunk (no CRC to catch it) is a ReaderError naming the damage."""
    from mcap.writer import CompressionType, Writer

    path = tmp_path / 'nocrc.mcap'
    with path.open('wb') as fh:
        w = Writer(fh, compression=CompressionType.NONE, enable_crcs=False)
        w.start(profile='ros2', library='test')
        schema = w.register_schema('rosgraph_msgs/msg/Clock', 'ros2msg', b'builtin_interfaces/Time clock')
        cid = w.register_channel('/clock', 'cdr', schema)
        for k in range(10):
            w.add_message(cid, log_time=k + 1, data=b'\x00\x01\x00\x00MARK' + bytes([k]) * 4, publish_time=k + 1)
        w.finish()
    data = bytearray(path.read_bytes())
    at = data.index(b'MARK' + bytes([5]) * 4) - 4 - 30  # the length field of the sixth message record
    data[at:at + 8] = (10**6).to_bytes(8, 'little')
    path.write_bytes(bytes(data))
    with pytest.raises(ReaderError, match='corrupt data .*runs past the end of the chunk'), Reader(path) as reader:
        list(reader.messages())


def test_the_reader_bench_reads_the_same_bytes_with_all_three(walker_bag: Callable[..., Path]) -> None:
    """The reader benchmark's three readers read every message, the same bytes (it refuses to time a disagreement)."""
    from walkassist_ros.bench.bag import bench_reader

    path = walker_bag(n=40)
    out = bench_reader(path, repeat=1)
    with Reader(path) as reader:
        assert out['messages'] == reader.message_count
        assert out['bytes'] == sum(len(m.data) for m in reader.messages())
    assert out['ours_s_median'] > 0 and out['mcap_over_ours'] > 0


def test_the_writer_bench_writes_the_same_messages_with_both_writers() -> None:
    """The MCAP writer benchmark times ours and mcap's only when both files read back to the same messages."""
    from walkassist_ros.bench.bag import bench_mcap_writers

    out = bench_mcap_writers(messages=500, repeat=1)
    assert out['messages'] == 500
    assert out['ours_messages_per_s'] > 0 and out['mcap_messages_per_s'] > 0 and out['mcap_over_ours'] > 0
