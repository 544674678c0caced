"""Tests of walkassist_ros.bag.piped: a Writer in a child process writes the same bytes, and fails as loudly."""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import pytest
from bag_samples import WALKER_TYPES

from walkassist_ros.bag import Reader, Writer, WriterError
from walkassist_ros.bag.piped import BATCH, PipedWriter

_OPTIONS: dict[str, Any] = {'compression': 'zstd', 'chunk_size': 4096, 'autoflush': False,
                            'flush_interval': float('inf'), 'trim': False, 'custom_data': {'k': 'v'}}


def _write(writer: Any, records: list[tuple[str, int, bytes]]) -> None:
    writer.open()
    try:
        for topic, msgtype in WALKER_TYPES:
            writer.add_topic(topic, msgtype, [{'reliability': 'reliable', 'depth': 10}])
        appenders = {topic: writer.appender(topic) for topic, _ in WALKER_TYPES}
        for topic, t, data in records:
            appenders[topic](t, data)
    finally:
        writer.close()


def _records(n: int, seed: int = 1) -> list[tuple[str, int, bytes]]:
    rng = random.Random(seed)
    topics = [t for t, _ in WALKER_TYPES]
    t = 1_700_000_000_000_000_000
    out = []
    for _ in range(n):
        t += rng.choice([0, 1_000, 5_000_000])
        out.append((rng.choice(topics), t, rng.randbytes(rng.randrange(4, 300))))
    return out


def test_the_same_bytes_as_a_writer_here(tmp_path: Path) -> None:
    """The same calls give the same MCAP file and metadata.yaml, byte for byte (many chunks and batches)."""
    records = _records(3 * BATCH + 17)
    _write(Writer(tmp_path / 'here' / 'bag', **_OPTIONS), records)
    _write(PipedWriter(tmp_path / 'piped' / 'bag', **_OPTIONS), records)
    here = (tmp_path / 'here' / 'bag' / 'bag_0.mcap').read_bytes()
    piped = (tmp_path / 'piped' / 'bag' / 'bag_0.mcap').read_bytes()
    assert len(here) > 20 * 4096
    assert here == piped
    meta = (tmp_path / 'here' / 'bag' / 'metadata.yaml').read_text()
    assert meta == (tmp_path / 'piped' / 'bag' / 'metadata.yaml').read_text()
    with Reader(tmp_path / 'piped' / 'bag') as reader:
        assert [(m.topic, m.log_time_ns, m.data) for m in reader.messages()] == records


def test_batches_of_one_log_time_give_the_same_bytes(tmp_path: Path) -> None:
    """batch_appender here and in the child: the same file (an instant's messages in one call), its errors at once."""
    topics = [t for t, _ in WALKER_TYPES]
    rng = random.Random(3)
    instants = [(1_000 * k, [rng.randbytes(rng.randrange(4, 200)) for _ in topics]) for k in range(2 * BATCH)]
    files = []
    for name, cls in (('here', Writer), ('piped', PipedWriter)):
        writer = cls(tmp_path / name / 'bag', **_OPTIONS)
        writer.open()
        for topic, msgtype in WALKER_TYPES:
            writer.add_topic(topic, msgtype)
        append = writer.batch_appender(topics, locked=False)
        for t, datas in instants:
            append(t, datas)
        with pytest.raises(WriterError, match='messages for'):
            append(5, [b''])
        writer.close()
        files.append((tmp_path / name / 'bag' / 'bag_0.mcap').read_bytes())
    assert files[0] == files[1]


def test_an_existing_bag_is_refused_at_open(tmp_path: Path) -> None:
    """Opening over an existing path raises the Writer's WriterError at once, and the path is left alone."""
    (tmp_path / 'b').mkdir()
    (tmp_path / 'b' / 'notes.txt').write_text('keep')
    with pytest.raises(WriterError, match='exists; pass overwrite=True'):
        PipedWriter(tmp_path / 'b').open()
    assert (tmp_path / 'b' / 'notes.txt').read_text() == 'keep'


def test_topic_errors_and_bad_records_are_raised_at_once(tmp_path: Path) -> None:
    """An unknown type, a topic not added and a negative log time: WriterError where the call is made."""
    writer = PipedWriter(tmp_path / 'b', autoflush=False).open()
    try:
        with pytest.raises(WriterError, match='no_such_pkg'):
            writer.add_topic('/x', 'no_such_pkg/msg/Nothing')
        with pytest.raises(WriterError, match='was not added'):
            writer.appender('/y')
        writer.add_topic('/wheel_states', 'sensor_msgs/msg/JointState')
        append = writer.appender('/wheel_states')
        with pytest.raises(WriterError, match='negative log time'):
            append(-1, b'\x00\x01\x00\x00')
        append(5, b'\x00\x01\x00\x00')
        writer.sync()
    finally:
        writer.close()
    with Reader(tmp_path / 'b') as reader:
        assert [m.log_time_ns for m in reader.messages()] == [5]


def test_a_writer_process_that_dies_is_a_writer_error(tmp_path: Path) -> None:
    """The child killed: the next hand-over (or sync, or close) raises WriterError; nothing hangs."""
    writer = PipedWriter(tmp_path / 'b', autoflush=False).open()
    writer.add_topic('/wheel_states', 'sensor_msgs/msg/JointState')
    append = writer.appender('/wheel_states')
    writer._proc.kill()  # noqa: SLF001
    writer._proc.wait()  # noqa: SLF001
    with pytest.raises(WriterError, match='writer process ended'):
        for k in range(2 * BATCH):
            append(k, b'\x00\x01\x00\x00')
        writer.sync()
    writer.close()  # closed already: nothing more to do
    with pytest.raises(WriterError, match='closed'):
        writer.appender('/wheel_states')


def test_a_caller_that_goes_away_leaves_a_closed_bag(tmp_path: Path) -> None:
    """The caller ends without close (its pipe closed): the child closes the bag with what it was handed."""
    writer = PipedWriter(tmp_path / 'b', autoflush=False).open()
    writer.add_topic('/wheel_states', 'sensor_msgs/msg/JointState')
    append = writer.appender('/wheel_states')
    for k in range(10):
        append(k, b'\x00\x01\x00\x00')
    writer.sync()
    proc = writer._proc  # noqa: SLF001
    proc.stdin.close()
    assert proc.wait(timeout=30) == 0
    with Reader(tmp_path / 'b') as reader:
        assert len(list(reader.messages())) == 10
