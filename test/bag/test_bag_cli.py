"""Tests of the bag commands of walkassist_ros.cli: bag info, bag recover, one line on bad input."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from walkassist_ros.cli import main


def test_bag_info_prints_topics(walker_bag: Callable[..., Path], capsys: pytest.CaptureFixture[str]) -> None:
    """``walkassist bag info`` lists the topics with types and counts."""
    path = walker_bag(n=3)
    assert main(['bag', 'info', str(path)]) == 0
    out = capsys.readouterr().out
    assert 'sensor_msgs/msg/JointState' in out and 'Messages:          30' in out


def test_bag_recover_completes(walker_bag: Callable[..., Path], capsys: pytest.CaptureFixture[str]) -> None:
    """``walkassist bag recover`` rewrites a truncated bag and says so."""
    path = walker_bag(n=200, chunk_size=1000)
    file = path / 'session_0.mcap'
    file.write_bytes(file.read_bytes()[:-5000])
    (path / 'metadata.yaml').unlink()
    assert main(['bag', 'recover', str(path)]) == 0
    assert 'recovered' in capsys.readouterr().out
    assert main(['bag', 'info', str(path.with_name('session_recovered'))]) == 0


@pytest.mark.parametrize('command', ['info', 'recover'])
def test_bad_path_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str) -> None:
    """A non-bag path gives exit code 2 and one error line."""
    (tmp_path / 'x.mcap').write_text('hello')
    assert main(['bag', command, str(tmp_path / 'x.mcap')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('walkassist: error:')


def test_bag_info_prints_epoch_times_digit_for_digit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Start, end and duration come from the integer nanoseconds: every digit exact."""
    from bag_samples import make_message

    from walkassist_ros.bag import Writer

    with Writer(tmp_path / 'b') as w:
        w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        w.write_message('/clock', make_message('rosgraph_msgs/msg/Clock', 1), 1_700_000_000_123_456_789)
        w.write_message('/clock', make_message('rosgraph_msgs/msg/Clock', 2), 1_700_000_003_987_654_321)
    assert main(['bag', 'info', str(tmp_path / 'b')]) == 0
    out = capsys.readouterr().out
    assert 'Start:             1700000000.123456789 s (1700000000123456789 ns)' in out
    assert 'End:               1700000003.987654321 s (1700000003987654321 ns)' in out
    assert 'Duration:          3.864197532 s' in out
