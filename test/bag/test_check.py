"""Tests of walkassist bag check (and bag info --check): every chunk, CRC, size and index read and verified."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

from walkassist_ros.bag.check import check_bag
from walkassist_ros.cli import main


def _chunk_indexes(file: Path) -> list:  # noqa: ANN401 - mcap's records
    from mcap.reader import make_reader

    with file.open('rb') as fh:
        return sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)


def _damage(file: Path, offset: int, mask: int = 0xFF) -> None:
    data = bytearray(file.read_bytes())
    data[offset] ^= mask
    file.write_bytes(bytes(data))


def test_a_healthy_bag_checks_out(walker_bag: Callable[..., Path], capsys: pytest.CaptureFixture[str]) -> None:
    """Exit 0 and one line saying what was read."""
    bag = walker_bag(n=50, chunk_size=2000)
    assert main(['bag', 'check', str(bag)]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith(f'{bag}: healthy (1 file,') and '500 messages on 10 topics' in out[0]


def test_damaged_chunks_are_named_and_info_check_fails(walker_bag: Callable[..., Path],
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Bag info alone reads the summary (exit 0); bag check and info --check name each damaged chunk, exit 1."""
    bag = walker_bag(n=50, chunk_size=2000)
    file = bag / 'session_0.mcap'
    chunks = _chunk_indexes(file)
    for k in (2, 5):
        ci = chunks[k]
        _damage(file, ci.chunk_start_offset + 9 + 40 + len(ci.compression) + ci.compressed_size // 2)
    assert main(['bag', 'info', str(bag)]) == 0
    capsys.readouterr()
    for argv in (['bag', 'check', str(bag)], ['bag', 'info', '--check', str(bag)]):
        assert main(argv) == 1
        out = capsys.readouterr().out
        for k in (2, 5):
            assert f'{file}: byte {chunks[k].chunk_start_offset}: damaged chunk' in out
        assert f'{bag}/metadata.yaml: lists 500 messages' in out
        assert out.strip().splitlines()[-1].startswith(f'{bag}: damaged:')


@pytest.mark.parametrize(('where', 'expected'), [
    ('index entry time', 'the message index records do not match the chunk'),
    ('summary', 'summary fails its CRC'),
    ('chunk start time', 'the chunk index differs from the chunk'),
])
def test_indexes_and_summary_are_verified(walker_bag: Callable[..., Path], where: str, expected: str) -> None:
    """A wrong log time in a message index, a damaged summary, a chunk time unlike its index: each is named."""
    bag = walker_bag(n=50, chunk_size=2000)
    file = bag / 'session_0.mcap'
    ci = _chunk_indexes(file)[3]
    if where == 'index entry time':
        _damage(file, min(ci.message_index_offsets.values()) + 9 + 6 + 2, 0x01)
    elif where == 'summary':
        _damage(file, file.stat().st_size - 8 - 29 - 40, 0x01)  # inside the summary offsets, before the footer
    else:
        _damage(file, ci.chunk_start_offset + 9 + 1, 0x01)
    report = check_bag(bag)
    assert not report.healthy
    assert any(expected in line for line in report.problems()), report.problems()


def test_metadata_yaml_that_disagrees_is_named(walker_bag: Callable[..., Path]) -> None:
    """metadata.yaml counting other than the file: a problem naming metadata.yaml and the topic."""
    bag = walker_bag(n=5)
    meta_file = bag / 'metadata.yaml'
    data = yaml.safe_load(meta_file.read_text())
    data['rosbag2_bagfile_information']['topics_with_message_count'][0]['message_count'] = 7
    meta_file.write_text(yaml.safe_dump(data))
    problems = check_bag(bag).problems()
    assert problems == [f'{meta_file}: topic /wheel_states has message_count 7, the files hold 5']


def test_an_unfinished_file_is_reported(walker_bag: Callable[..., Path]) -> None:
    """A file cut short (a killed recorder): the cut and the missing DataEnd are named."""
    bag = walker_bag(n=50, chunk_size=2000)
    file = bag / 'session_0.mcap'
    data = file.read_bytes()
    # halfway through the chunk that holds the middle of the file (chunks close on the wall clock too,
    # so a cut at half the file's length could fall between two records)
    middle = [c for c in _chunk_indexes(file) if c.chunk_start_offset + c.chunk_length > len(data) // 2][0]
    file.write_bytes(data[:middle.chunk_start_offset + middle.chunk_length // 2])
    (bag / 'metadata.yaml').unlink()
    text = check_bag(bag).format()
    assert 'the file ends inside a record' in text and 'metadata.yaml: missing' in text
