"""Tests of walkassist bag convert: sqlite3 (.db3) bags into MCAP, byte for byte, metadata kept."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from bag_samples import WALKER_TYPES

from walkassist_ros.bag import Reader, ReaderError, WriterError, info
from walkassist_ros.bag.convert import convert
from walkassist_ros.cli import main


def to_sqlite(src: Path, dst: Path, version: int = 9, custom: dict[str, str] | None = None) -> Path:
    """Rewrite the MCAP bag ``src`` as a rosbags-written sqlite3 bag ``dst`` (same bytes, times and order)."""
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as RosbagsWriter
    from rosbags.typesys import Stores, get_typestore

    from walkassist_ros.bag.scan import scan_file

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(src) as reader:
        topics = {name: t.type for name, t in reader.topics.items()}
        files = list(reader.files)
    with RosbagsWriter(dst, version=version, storage_plugin=StoragePlugin.SQLITE3) as w:
        for key, value in (custom or {}).items():
            w.set_custom_data(key, value)
        conns = {name: w.add_connection(name, msgtype, typestore=store) for name, msgtype in topics.items()}
        for file in files:  # in file order, so that messages of equal times keep their order
            scan = scan_file(file)
            by_channel = {cid: ch.topic for cid, ch in scan.channels.items()}
            for cid, _, log_time, _, data in scan.messages:
                w.write(conns[by_channel[cid]], log_time, data)
    return dst


def _rosbags_rows(path: Path) -> list[tuple[str, int, bytes]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


@pytest.mark.parametrize('version', [8, 9])
def test_convert_keeps_every_message_byte_for_byte(walker_bag: Callable[..., Path], tmp_path: Path,
                                                   version: int) -> None:
    """Every message of a sqlite3 bag (rosbags-written, v8 or v9) is in the MCAP bag, bytes and times equal."""
    db3 = to_sqlite(walker_bag(n=30), tmp_path / 'db', version, {'operator': 'anna'})
    assert next(db3.glob('*.db3'))
    result = convert(db3)
    assert result.out == tmp_path / 'db_mcap' and result.messages == 30 * len(WALKER_TYPES)
    with Reader(result.out) as reader:
        got = [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]
        assert {t.name: t.type for t in reader.topics.values()} == dict(WALKER_TYPES)
    assert got == _rosbags_rows(db3)
    meta = yaml.safe_load((result.out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == version and meta['custom_data'] == {'operator': 'anna'}
    assert meta['storage_identifier'] == 'mcap' and meta['ros_distro'] == 'rosbags'
    assert meta['message_count'] == 30 * len(WALKER_TYPES)
    assert info(result.out).message_count == 30 * len(WALKER_TYPES)


def test_other_commands_point_to_convert(walker_bag: Callable[..., Path], tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """Bag info, replay and plot on a sqlite3 bag: one line saying to convert it; bag convert then works."""
    db3 = to_sqlite(walker_bag(n=3), tmp_path / 'db')
    for argv in (['bag', 'info', str(db3)], ['bag', 'info', str(next(db3.glob('*.db3')))],
                 ['replay', str(db3), '--quiet'], ['plot', str(db3), '--out', str(tmp_path / 'f'), '--quiet']):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f'walkassist bag convert {db3}' in err[0]
    assert main(['bag', 'convert', str(db3)]) == 0
    assert 'converted 30 messages' in capsys.readouterr().out
    assert main(['bag', 'check', str(tmp_path / 'db_mcap')]) == 0


def test_convert_refuses_what_it_cannot_convert(walker_bag: Callable[..., Path], tmp_path: Path) -> None:
    """An MCAP bag, a text file named .db3 and an existing output are refused in one line; the source is kept."""
    mcap = walker_bag(n=2)
    with pytest.raises(ReaderError, match='not a sqlite3 bag'):
        convert(mcap)
    fake = tmp_path / 'fake.db3'
    fake.write_text('not sqlite')
    with pytest.raises(ReaderError, match='fake.db3'):
        convert(fake)
    db3 = to_sqlite(mcap, tmp_path / 'db')
    before = {p.name: p.read_bytes() for p in db3.iterdir()}
    (tmp_path / 'taken').mkdir()
    (tmp_path / 'taken' / 'notes.txt').write_text('mine')
    with pytest.raises(WriterError, match='taken'):
        convert(db3, tmp_path / 'taken', overwrite=True)
    assert convert(db3, tmp_path / 'fresh').messages == 2 * len(WALKER_TYPES)
    assert {p.name: p.read_bytes() for p in db3.iterdir()} == before
