"""Tests of walkassist_ros.bag.recover: completing what a killed recorder left."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from bag_samples import WALKER_TYPES, make_message

from walkassist_ros.bag import ReaderError, Writer, info, recover


def _rosbags_count(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        n = 0
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            n += 1
        return n


def _open_writer_copy(tmp_path: Path, n_flushed: int, n_open: int) -> Path:
    """Write n_flushed messages per topic and flush, n_open more unflushed; copy the bag as it is on disk."""
    writer = Writer(tmp_path / 'live', autoflush=False, flush_interval=3600)
    writer.open()
    for topic, msgtype in WALKER_TYPES:
        writer.add_topic(topic, msgtype)
    t = 1_000_000_000
    for i in range(n_flushed + n_open):
        if i == n_flushed:
            writer.flush()
        for topic, msgtype in WALKER_TYPES:
            writer.write_message(topic, make_message(msgtype, i), t)
            t += 1000
    copy = tmp_path / 'killed'
    shutil.copytree(tmp_path / 'live', copy)
    writer.close()
    return copy


def test_recover_after_simulated_kill(tmp_path: Path) -> None:
    """A copy of an open bag (no summary, no metadata.yaml) becomes a complete bag with the flushed messages."""
    copy = _open_writer_copy(tmp_path, n_flushed=20, n_open=5)
    assert not (copy / 'metadata.yaml').exists()
    with pytest.raises(ReaderError, match='walkassist bag recover'):
        info(copy)
    result = recover(copy, in_place=True)
    assert result.rewritten and result.messages == 20 * len(WALKER_TYPES)
    assert result.topics == len(WALKER_TYPES)
    bag = info(copy)
    assert bag.message_count == 20 * len(WALKER_TYPES)
    assert _rosbags_count(copy) == 20 * len(WALKER_TYPES)
    assert 'recovered 200 messages' in result.summary()


def test_recover_file_cut_inside_a_chunk(tmp_path: Path) -> None:
    """A file cut in the middle of a chunk keeps every chunk before the cut."""
    writer = Writer(tmp_path / 'cut', chunk_size=2000)
    writer.open()
    writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    for i in range(1000):
        writer.write_message('/clock', make_message('rosgraph_msgs/msg/Clock', i), i)
    writer.close()
    file = tmp_path / 'cut' / 'cut_0.mcap'
    data = file.read_bytes()
    file.write_bytes(data[:len(data) // 2])
    (tmp_path / 'cut' / 'metadata.yaml').unlink()
    result = recover(tmp_path / 'cut', in_place=True)
    assert 0 < result.messages < 1000 and result.lost_bytes > 0
    with_times = info(tmp_path / 'cut')
    assert with_times.message_count == result.messages
    assert _rosbags_count(tmp_path / 'cut') == result.messages


def test_complete_bag_only_gets_metadata(walker_bag: Callable[..., Path]) -> None:
    """A complete bag whose metadata.yaml is missing is not rewritten, only re-indexed."""
    path = walker_bag(n=3)
    before = (path / 'session_0.mcap').read_bytes()
    (path / 'metadata.yaml').unlink()
    result = recover(path)
    assert result.action == 'metadata' and result.messages == 3 * len(WALKER_TYPES)
    assert (path / 'session_0.mcap').read_bytes() == before
    assert _rosbags_count(path) == 3 * len(WALKER_TYPES)


def test_recover_rejects_non_bags(tmp_path: Path) -> None:
    """Empty, foreign and missing paths give one clear error."""
    with pytest.raises(ReaderError, match='no such bag'):
        recover(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(ReaderError, match='no .mcap file to recover'):
        recover(tmp_path / 'empty')
    (tmp_path / 'e.mcap').write_bytes(b'')
    with pytest.raises(ReaderError, match='nothing to recover \\(the file is empty\\)'):
        recover(tmp_path / 'e.mcap')
    (tmp_path / 't.mcap').write_text('not mcap, just text')
    with pytest.raises(ReaderError, match='bad magic'):
        recover(tmp_path / 't.mcap')


_CHILD = """
import sys, time
from walkassist_ros.bag import Writer
from rosgraph_msgs.msg import Clock
w = Writer(sys.argv[1]).open()
w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
print('ready', flush=True)
i = 0
while True:
    now = time.time_ns()
    m = Clock(); m.clock.sec = now // 10**9; m.clock.nanosec = now % 10**9
    w.write_message('/clock', m, now)
    i += 1
    time.sleep(0.001)
"""


def test_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    """A writer process killed with SIGKILL leaves a bag that recovers up to less than 1 s before the kill."""
    bag = tmp_path / 'sigkill'
    proc = subprocess.Popen([sys.executable, '-c', _CHILD, str(bag)], stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ))
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == 'ready'
        time.sleep(2.0)
        killed_at = time.time_ns()
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    result = recover(bag, in_place=True)
    assert result.messages > 100
    last = info(bag).end_ns
    assert killed_at - last < 1_000_000_000
