"""Tests of bag recover on damaged files: every intact chunk kept, losses reported, healthy bags untouched."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from bag_samples import WALKER_TYPES, make_message

from walkassist_ros.bag import Writer, recover

Row = tuple[str, int, int, int, bytes]  # topic, log time, publish time, sequence, data


def _write_bag(path: Path, compression: str = 'zstd', n: int = 300, **kwargs: Any) -> Path:
    with Writer(path, compression=compression, chunk_size=4000, **kwargs) as writer:
        for topic, msgtype in WALKER_TYPES:
            writer.add_topic(topic, msgtype)
        t = 1_700_000_000_123_456_789
        for i in range(n):
            for topic, msgtype in WALKER_TYPES:
                writer.write_message(topic, make_message(msgtype, i), t)
                t += 1_000_003
    return path


def _chunks_by_mcap(original: bytes, damaged: bytes | None = None) -> list[tuple[Any, list[Row] | None]]:
    """(chunk index, its messages) of each chunk of ``original``, read with the mcap library's own reader.

    With ``damaged``, a chunk that the library cannot read there with its CRC check gives None.
    """
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    summary = make_reader(io.BytesIO(original)).get_summary()
    assert summary is not None
    out: list[tuple[Any, list[Row] | None]] = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        source = original if damaged is None else damaged
        record = source[ci.chunk_start_offset:ci.chunk_start_offset + ci.chunk_length]
        try:
            chunk = next(iter(StreamReader(io.BytesIO(record), skip_magic=True, emit_chunks=True).records))
            rows = [(summary.channels[r.channel_id].topic, r.log_time, r.publish_time, r.sequence, bytes(r.data))
                    for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
        except Exception:  # noqa: BLE001 - the library's reader fails in several ways on damaged data
            rows = None
        out.append((ci, rows))
    return out


def _messages_by_mcap(bag: Path) -> list[Row]:
    """Every message of a (healthy) bag's one MCAP file, in file order, through the mcap library."""
    from mcap.reader import make_reader

    (file,) = sorted(bag.glob('*.mcap'))
    with file.open('rb') as fh:
        return [(ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, ch, m in make_reader(fh, validate_crcs=True).iter_messages(log_time_order=False)]


def _flip(data: bytearray, offset: int, mask: int = 0xFF) -> None:
    data[offset] ^= mask


def _data_offset(ci: Any) -> int:
    """Where the chunk's compressed records start in the file."""
    return ci.chunk_start_offset + 9 + 40 + len(ci.compression)


@pytest.mark.parametrize('compression', ['zstd', 'lz4', ''])
def test_byte_flips_in_several_chunks_keep_every_intact_chunk(tmp_path: Path, compression: str) -> None:
    """One flipped byte in each of four chunks: every message of every other chunk is recovered, in order."""
    bag = _write_bag(tmp_path / 's', compression)
    file = bag / 's_0.mcap'
    original = file.read_bytes()
    chunks = _chunks_by_mcap(original)
    assert len(chunks) > 40
    data = bytearray(original)
    damaged_chunks = [3, 10, 20, len(chunks) - 2]
    for k, where in zip(damaged_chunks, (0.0, 0.5, 0.9, 0.3)):
        ci = chunks[k][0]
        _flip(data, _data_offset(ci) + int(where * (ci.compressed_size - 1)))
    file.write_bytes(bytes(data))
    readable = _chunks_by_mcap(original, bytes(data))
    assert [k for k, (_, rows) in enumerate(readable) if rows is None] == damaged_chunks
    expected = [row for _, rows in readable if rows is not None for row in rows]

    result = recover(bag)

    assert result.out == tmp_path / 's_recovered' and result.action == 'rewritten'
    assert file.read_bytes() == bytes(data)  # the original is left as it was
    assert _messages_by_mcap(result.out) == expected
    assert result.messages == len(expected) and result.expected == 300 * len(WALKER_TYPES)
    lost = {loss.offset: loss for loss in result.losses}
    assert sorted(lost) == [chunks[k][0].chunk_start_offset for k in damaged_chunks]
    for k in damaged_chunks:
        ci, rows = chunks[k]
        assert rows is not None
        loss = lost[ci.chunk_start_offset]
        counts: dict[str, int] = {}
        for row in rows:
            counts[row[0]] = counts.get(row[0], 0) + 1
        assert loss.counts == counts
        assert (loss.start_ns, loss.end_ns) == (min(r[1] for r in rows), max(r[1] for r in rows))
    text = result.summary()
    assert f'lost in the chunk at byte {chunks[3][0].chunk_start_offset}' in text
    assert f'recovered {len(expected)} of {300 * len(WALKER_TYPES)} messages' in text


def _field(ci: Any, name: str) -> tuple[int, int]:
    """(offset of the field's byte to damage, bit mask) of a size field of a chunk or its first message index."""
    start = ci.chunk_start_offset
    if name == 'record length, high bit':
        return start + 1 + 3, 0x10
    if name == 'record length, low bit':
        return start + 1, 0x01
    if name == 'compressed_size':
        return start + 9 + 32 + len(ci.compression) + 1, 0x02
    if name == 'uncompressed_size':
        return start + 9 + 16, 0x04
    if name == 'message index length':
        return min(ci.message_index_offsets.values()) + 2, 0x01
    if name == 'message index entries length':
        return min(ci.message_index_offsets.values()) + 9 + 2, 0x01
    raise AssertionError(name)


@pytest.mark.parametrize('name', ['record length, high bit', 'record length, low bit', 'compressed_size',
                                  'uncompressed_size', 'message index length', 'message index entries length'])
def test_a_corrupt_size_field_loses_nothing(tmp_path: Path, name: str) -> None:
    """One bit flipped in a redundant size field of a chunk: every message of the bag is recovered."""
    bag = _write_bag(tmp_path / 's')
    file = bag / 's_0.mcap'
    original = file.read_bytes()
    chunks = _chunks_by_mcap(original)
    data = bytearray(original)
    offset, mask = _field(chunks[7][0], name)
    _flip(data, offset, mask)
    file.write_bytes(bytes(data))

    result = recover(bag)

    assert _messages_by_mcap(result.out) == [row for _, rows in chunks for row in rows or []]
    assert result.messages == 300 * len(WALKER_TYPES) and not result.losses
    assert result.problems  # the damage is reported


def _snapshot(root: Path) -> dict[str, tuple[int, bytes]]:
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, p.read_bytes() if p.is_file() else b'')
            for p in sorted(root.rglob('*'))}


def _rosbags_bag(path: Path, version: int, n: int = 100) -> Path:
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as RosbagsWriter
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    clock, time = store.types['rosgraph_msgs/msg/Clock'], store.types['builtin_interfaces/msg/Time']
    with RosbagsWriter(path, version=version, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.set_custom_data('operator', 'anna')
        conn = writer.add_connection('/clock', 'rosgraph_msgs/msg/Clock', typestore=store)
        for i in range(n):
            writer.write(conn, 1_000 + i, store.serialize_cdr(clock(clock=time(sec=i, nanosec=7)),
                                                              'rosgraph_msgs/msg/Clock'))
    return path


@pytest.mark.parametrize('maker', ['ours', 'rosbags v8', 'rosbags v9'])
def test_recover_on_a_healthy_bag_writes_nothing(tmp_path: Path, maker: str) -> None:
    """A healthy bag (ours or rosbags', version 8 or 9) is not touched: same files, bytes and mtimes."""
    bag = tmp_path / 'b'
    if maker == 'ours':
        _write_bag(bag, custom_data={'operator': 'anna'})
    else:
        _rosbags_bag(bag, int(maker[-1]))
    before = _snapshot(tmp_path)
    result = recover(bag)
    assert result.action == 'healthy' and result.out is None
    assert _snapshot(tmp_path) == before
    assert 'nothing written' in result.summary()


def test_unfinished_rosbags_v8_bag_keeps_its_metadata(tmp_path: Path) -> None:
    """A v8 bag whose summary is cut off recovers with its version, distro, custom_data, hash and QoS kept."""
    from rosbags.highlevel import AnyReader

    bag = _rosbags_bag(tmp_path / 'b', 8)
    old = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    (file,) = bag.glob('*.mcap')
    data = file.read_bytes()
    file.write_bytes(data[:len(data) - 40])  # the footer and part of the summary are gone

    result = recover(bag)

    new = yaml.safe_load((result.out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert new['version'] == 8 and new['ros_distro'] == 'rosbags'
    assert new['custom_data'] == {'operator': 'anna'}
    (entry,) = new['topics_with_message_count']
    assert entry['topic_metadata'] == old['topics_with_message_count'][0]['topic_metadata']
    assert new['message_count'] == 100 and new['relative_file_paths'] == [result.out_file.name]
    with AnyReader([result.out]) as reader:
        assert sum(1 for _ in reader.messages()) == 100


def test_metadata_of_the_wrong_shape_comes_back_from_the_mcap_record(tmp_path: Path) -> None:
    """metadata.yaml of the wrong shape: the new bag's metadata is the MCAP 'rosbag2' record's (custom_data kept)."""
    bag = _write_bag(tmp_path / 's', n=20, custom_data={'site': 'ward 3'})
    (bag / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2]\n')
    result = recover(bag)
    assert result.action == 'rewritten' and result.metadata_source == "the MCAP 'rosbag2' record"
    new = yaml.safe_load((result.out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert new['custom_data'] == {'site': 'ward 3'} and new['message_count'] == 20 * len(WALKER_TYPES)
    assert (bag / 'metadata.yaml').read_text() == 'rosbag2_bagfile_information: [1, 2]\n'


def test_in_place_replaces_and_keeps_the_original_on_request(tmp_path: Path) -> None:
    """--in-place puts the repaired file in the original's place; keep_original keeps the old one as .orig."""
    bag = _write_bag(tmp_path / 's')
    file = bag / 's_0.mcap'
    data = bytearray(file.read_bytes())
    ci = _chunks_by_mcap(bytes(data))[5][0]
    _flip(data, _data_offset(ci) + 3)
    file.write_bytes(bytes(data))
    result = recover(bag, in_place=True, keep_original=True)
    assert result.out == bag and result.out_file == file
    assert (bag / 's_0.mcap.orig').read_bytes() == bytes(data)
    assert recover(bag).action == 'healthy'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['s']


def test_an_existing_output_is_not_replaced(tmp_path: Path) -> None:
    """The default output bag exists: refused without overwrite."""
    from walkassist_ros.bag import WriterError

    bag = _write_bag(tmp_path / 's', n=30)
    file = bag / 's_0.mcap'
    file.write_bytes(file.read_bytes()[:-100])
    (tmp_path / 's_recovered').mkdir()
    (tmp_path / 's_recovered' / 'notes.txt').write_text('mine')
    with pytest.raises(WriterError, match='s_recovered exists'):
        recover(bag)
    assert recover(bag, out=tmp_path / 'elsewhere').messages > 0


def test_recover_reads_what_a_killed_writer_left(walker_bag: Callable[..., Path]) -> None:
    """A file cut inside a chunk keeps every whole chunk before the cut and reports the unreadable tail."""
    bag = walker_bag(n=200, chunk_size=1000)
    file = bag / 'session_0.mcap'
    original = file.read_bytes()
    chunks = _chunks_by_mcap(original)
    cut = chunks[10][0].chunk_start_offset + 50
    file.write_bytes(original[:cut])
    (bag / 'metadata.yaml').unlink()
    result = recover(bag)
    assert _messages_by_mcap(result.out) == [row for _, rows in chunks[:10] for row in rows or []]
    assert result.lost_bytes == cut - chunks[10][0].chunk_start_offset
    assert 'unreadable: 50 bytes' in result.summary()
