"""walkassist replay: the real mpc_controller on a recorded session, deterministic, compared with the recording."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from replay_session import copy_bag, messages, record


@pytest.fixture(scope='module')
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorded graph session: the S-shaped scenario, 1.5 s of walk time."""
    return record(tmp_path_factory.mktemp('session') / 'session')


@pytest.fixture(scope='module')
def replayed(session: Path, tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """The session replayed once with unchanged parameters."""
    from walkassist_ros.session.replay import replay

    return replay(session, out=tmp_path_factory.mktemp('first') / 'out')


def test_two_replays_are_byte_identical(session: Path, replayed, tmp_path: Path) -> None:  # noqa: ANN001
    """Two replays of the same bag with the same parameters write the same raw CDR bytes and the same files."""
    from walkassist_ros.session.replay import replay

    again = replay(session, out=tmp_path / 'out')
    assert messages(again.out) == messages(replayed.out)
    assert (again.out / 'out_0.mcap').read_bytes() == (replayed.out / 'out_0.mcap').read_bytes()
    assert (again.out / 'metadata.yaml').read_bytes() == (replayed.out / 'metadata.yaml').read_bytes()


def test_topics_transport_gives_the_same_bytes(session: Path, replayed, tmp_path: Path) -> None:  # noqa: ANN001
    """Feeding the controller over DDS in lock-step gives the bag the direct transport gives."""
    from walkassist_ros.session.replay import replay

    over_dds = replay(session, out=tmp_path / 'out', transport='topics')
    assert (over_dds.out / 'out_0.mcap').read_bytes() == (replayed.out / 'out_0.mcap').read_bytes()


def test_replay_reproduces_the_recorded_commands(replayed) -> None:  # noqa: ANN001
    """With the recorded parameters the replayed torque commands match the recorded ones."""
    cmd = replayed.comparison('wheel_torque_cmd')
    assert cmd is not None and cmd.recorded > 250
    assert cmd.matched == cmd.recorded
    assert cmd.max_diff <= 1e-9 and cmd.diverged == 0 and cmd.first_divergence is None
    assert replayed.identical
    assert any('recorded' in s for s in replayed.parameter_sources)


def test_input_order_within_an_instant(session: Path, replayed, tmp_path: Path) -> None:  # noqa: ANN001
    """A session of the topic-level mock is replayed in the contract's order; the recorded order differs there."""
    from walkassist_ros.session.replay import ReplayError, replay

    assert replayed.order == 'contract'
    as_recorded = replay(session, out=tmp_path / 'rec', order='recorded')
    assert as_recorded.order == 'recorded'
    cmd = as_recorded.comparison('wheel_torque_cmd')
    assert cmd is not None and cmd.diverged > 0  # the recorder stores wheel_states before force and imu
    with pytest.raises(ReplayError, match='order must be one of'):
        replay(session, out=tmp_path / 'bad', order='sorted')


def test_replay_bag_holds_inputs_and_new_outputs(session: Path, replayed) -> None:  # noqa: ANN001
    """The replay bag has the recorded inputs byte for byte and the controller's outputs."""
    from walkassist_ros.bag import Reader

    with Reader(replayed.out) as r:
        topics = set(r.topics)
    assert {'/wheel_states', '/user_force', '/imu', '/waypoints', '/wheel_torque_cmd', '/odom',
            '/guidance_status', '/diagnostics'} <= topics
    inputs = {'/wheel_states', '/user_force', '/imu', '/waypoints'}
    recorded = [m for m in messages(session) if m[0] in inputs]
    assert sorted(m for m in messages(replayed.out) if m[0] in inputs) == sorted(recorded)


def test_changed_parameter_changes_the_commands(session: Path, tmp_path: Path) -> None:
    """A lower guidance.v_bar changes the commands, and the comparison names the first divergence."""
    from walkassist_ros.session.replay import replay

    params = tmp_path / 'slow.yaml'
    params.write_text('/**:\n  ros__parameters:\n    guidance:\n      v_bar: 0.1\n', encoding='utf-8')
    result = replay(session, params, tmp_path / 'out')
    cmd = result.comparison('wheel_torque_cmd')
    assert cmd is not None and cmd.diverged > 0 and cmd.max_diff > 1e-3
    assert cmd.first_divergence is not None and 0.0 <= cmd.first_divergence <= 1.6
    assert result.parameters['guidance.v_bar'] == 0.1
    assert 'first diverg' in result.format() and not result.identical


def test_a_slow_machine_gives_the_same_bytes(session: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A wall clock that races (a loaded machine) changes no byte: /diagnostics' rate limit stands still too."""
    import types

    from walkassist_ros.nodes import diagnostics
    from walkassist_ros.session.replay import replay

    params = tmp_path / 'slow.yaml'
    params.write_text('/**:\n  ros__parameters:\n    guidance:\n      v_bar: 0.1\n', encoding='utf-8')
    quick = replay(session, params, tmp_path / 'quick')
    wall = iter(range(10**9))
    monkeypatch.setattr(diagnostics, 'time', types.SimpleNamespace(monotonic=lambda: float(next(wall))))
    slow = replay(session, params, tmp_path / 'slow')
    assert next(wall) > 0  # the racing clock was used for the node's Diagnostics
    assert messages(slow.out) == messages(quick.out)


def test_missing_topic_is_named(session: Path, tmp_path: Path) -> None:
    """A bag without imu is refused with an error naming the topic and its type."""
    from walkassist_ros.session.replay import ReplayError, replay

    bag = copy_bag(session, tmp_path / 'no_imu', drop=['/imu'])
    with pytest.raises(ReplayError, match=r'no topic imu \(sensor_msgs/msg/Imu\)'):
        replay(bag, out=tmp_path / 'out')
    assert not (tmp_path / 'out').exists()


def test_wrong_type_is_named(session: Path, tmp_path: Path) -> None:
    """A topic of another type is refused with its name and both types."""
    from walkassist_ros.session.replay import ReplayError, replay

    bag = copy_bag(session, tmp_path / 'bad_type', retype={'/user_force': 'geometry_msgs/msg/PoseStamped'})
    with pytest.raises(ReplayError, match='/user_force has type geometry_msgs/msg/PoseStamped.*WrenchStamped'):
        replay(bag, out=tmp_path / 'out')


def test_namespaced_bag_from_another_tool_is_accepted(session: Path, tmp_path: Path) -> None:
    """Topics under a namespace (/walker1/...) are found; the outputs go into the same namespace."""
    from walkassist_ros.bag import Reader, Writer
    from walkassist_ros.session.replay import replay

    bag = tmp_path / 'ns'
    with Reader(session) as r, Writer(bag) as w:
        rename = {t: (t if t in ('/clock', '/diagnostics', '/parameter_events') else f'/walker1{t}') for t in r.topics}
        for name, info in r.topics.items():
            w.add_topic(rename[name], info.type, info.offered_qos_profiles)
        for m in r.messages():
            w.write(rename[m.topic], m.log_time_ns, m.data)
    result = replay(bag, out=tmp_path / 'out')
    with Reader(result.out) as r:
        assert '/walker1/wheel_torque_cmd' in r.topics
    assert result.comparison('wheel_torque_cmd').matched > 250


def test_corrupt_message_is_named_and_leaves_no_bag(session: Path, tmp_path: Path) -> None:
    """A wheel_states message cut short in an intact bag: ReaderError naming the topic and time, no output."""
    from walkassist_ros.bag import ReaderError
    from walkassist_ros.session.replay import replay

    cut = []

    def damage(k: int, topic: str, data: bytes) -> bytes:
        if topic == '/wheel_states' and not cut and k > 100:
            cut.append(k)
            return data[:30]
        return data

    bad = copy_bag(session, tmp_path / 'bad', damage=damage)
    expected = r'/wheel_states at log time \d+ ns: sensor_msgs/msg/JointState: (corrupt )?CDR'
    with pytest.raises(ReaderError, match=expected):
        replay(bad, out=tmp_path / 'out')
    assert not (tmp_path / 'out').exists()
    # a recorded command cut short: named, as there is nothing to compare it with
    cut.clear()

    def damage_cmd(k: int, topic: str, data: bytes) -> bytes:
        if topic == '/wheel_torque_cmd' and not cut and k > 300:
            cut.append(k)
            return data[:20]
        return data

    bad = copy_bag(session, tmp_path / 'bad_cmd', damage=damage_cmd)
    with pytest.raises(ReaderError, match='/wheel_torque_cmd: a recorded message is not valid CDR'):
        replay(bad, out=tmp_path / 'out')
    assert not (tmp_path / 'out').exists()


def test_existing_output_needs_overwrite(session: Path, replayed) -> None:  # noqa: ANN001
    """An existing output bag is not replaced without overwrite."""
    from walkassist_ros.bag import WriterError
    from walkassist_ros.session.replay import replay

    with pytest.raises(WriterError, match='exists'):
        replay(session, out=replayed.out)


def test_cli_replay_prints_the_comparison(session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``walkassist replay`` prints the comparison per topic and shows progress on stderr."""
    from walkassist_ros.cli import main

    assert main(['replay', str(session), '--out', str(tmp_path / 'out')]) == 0
    out, err = capsys.readouterr()
    assert 'wheel_torque_cmd' in out and 'effort [N m]' in out and 'x real time' in out
    assert 'replay: 100 %' in err


@pytest.mark.parametrize('damage', ['truncate', 'garbage', 'empty', 'missing'])
def test_cli_bad_bag_one_line(session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str) -> None:
    """A truncated, corrupt, empty or missing bag gives one line on stderr and exit code 2."""
    from walkassist_ros.cli import main

    bag = tmp_path / 'bad'
    if damage != 'missing':
        copy_bag(session, bag)
        mcap = bag / 'bad_0.mcap'
        data = mcap.read_bytes()
        if damage == 'truncate':
            mcap.write_bytes(data[:len(data) // 2])
        elif damage == 'garbage':
            mcap.write_bytes(data[:100] + bytes(len(data) - 200) + data[-100:])
        else:
            mcap.write_bytes(b'')
    assert main(['replay', str(bag), '--quiet', '--out', str(tmp_path / 'out')]) == 2
    out, err = capsys.readouterr()
    assert out == '' and err.count('\n') == 1 and err.startswith('walkassist: error: ')


def test_canonical_cdr_zeroes_padding() -> None:
    """The canonical form of a message does not depend on rclpy's uninitialised padding and round-trips."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import deserialize_message, serialize_message

    from walkassist_ros.bag.cdr import canonical

    msg = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.WARN, name='a', message='bc',
                                                   values=[KeyValue(key='k', value='v')])])
    forms = {canonical(serialize_message(msg), 'diagnostic_msgs/msg/DiagnosticArray') for _ in range(20)}
    assert len(forms) == 1
    (data,) = forms
    assert deserialize_message(data, DiagnosticArray) == msg


def _mcap_stream(bag: Path, topics: list[str]) -> list[tuple[str, str, int, bytes, int]]:
    """The messages of ``topics`` as the mcap library's own reader gives them in log-time order."""
    from mcap.reader import make_reader

    files = [bag] if bag.suffix == '.mcap' else sorted(bag.glob('*.mcap'))
    assert len(files) == 1
    with files[0].open('rb') as fh:
        return [(c.topic, s.name, m.log_time, m.data, m.publish_time)
                for s, c, m in make_reader(fh).iter_messages(topics=topics, log_time_order=True)]


def test_chunk_reader_gives_the_readers_stream(session: Path, replayed) -> None:  # noqa: ANN001
    """Reader.messages() (bag/chunks.py) yields the mcap library's stream: topics, types, times, bytes, order."""
    from walkassist_ros.bag import Reader

    for bag in (session, replayed.out):
        with Reader(bag) as r:
            for topics in (list(r.topics), ['/imu', '/clock']):
                assert [tuple(m) for m in r.messages(topics)] == _mcap_stream(Path(bag), topics)


def _overlapping_bag(path: Path, n: int, *, chunk_size: int, jitter: int, seed: int, imu_every: int) -> None:
    """A bag of ``n`` small /clock and /imu messages whose log times jitter by up to ``jitter`` ms (chunks overlap)."""
    import random

    from walkassist_ros.bag import Writer

    rng = random.Random(seed)
    with Writer(path, chunk_size=chunk_size) as writer:
        writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        writer.add_topic('/imu', 'sensor_msgs/msg/Imu')
        for k in range(n):
            t = 1_000_000 * (k + rng.randint(-jitter, jitter)) + 5_000_000_000
            writer.write('/clock' if k % imu_every else '/imu', t, bytes([0, 1, 0, 0]) + k.to_bytes(8, 'little'))


def test_chunk_reader_batches_are_its_stream(session: Path, tmp_path: Path) -> None:
    """Reader.message_batches() (the replay's) is messages() a list at a time, for overlapping chunks and ranges too."""
    from walkassist_ros.bag import BagMessage, Reader

    _overlapping_bag(tmp_path / 'bag', 300, chunk_size=500, jitter=20, seed=5, imu_every=4)
    for bag in (session, tmp_path / 'bag'):
        with Reader(bag) as r:
            for topics, window in ((None, {}), (['/imu', '/clock'], {}),
                                   (None, {'start_ns': r.start_ns + 40_000_000, 'end_ns': r.end_ns - 30_000_000})):
                batches = list(r.message_batches(topics, **window))
                assert all(batches) and all(type(m) is BagMessage for b in batches for m in b)
                assert [m for b in batches for m in b] == list(r.messages(topics, **window))
                assert len(batches) > 1 or bag == session  # (the session may fit in one chunk)


def test_clock_times_are_the_decoders(tmp_path: Path) -> None:
    """The replay's /clock times read in place are the generated decoder's, and its errors for bad data."""
    import random

    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from walkassist_ros.bag import ReaderError
    from walkassist_ros.bag.decode import message_decoder
    from walkassist_ros.session.replay.loop import clock_decoder
    from walkassist_ros.session.series import stamp_ns

    clock_ns, decode = clock_decoder(), message_decoder(Clock)
    rng = random.Random(7)
    for _ in range(200):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = rng.randint(-2**31, 2**31 - 1), rng.randint(0, 2**32 - 1)
        data = bytes(serialize_message(msg))
        for raw in (data, data + bytes(4)):
            assert clock_ns(raw) == stamp_ns(decode(raw).clock)
    for bad in (data[:10], data[:3], b'\x01\x01' + data[2:], b''):
        with pytest.raises(ReaderError) as expected:
            decode(bad)
        with pytest.raises(ReaderError, match=re.escape(str(expected.value))):
            clock_ns(bad)


def test_chunk_reader_orders_overlapping_chunks(tmp_path: Path) -> None:
    """Chunks whose times overlap and messages out of order in a chunk come out as the mcap library gives them."""
    from walkassist_ros.bag import Reader

    _overlapping_bag(tmp_path / 'bag', 400, chunk_size=700, jitter=30, seed=3, imu_every=3)
    with Reader(tmp_path / 'bag') as r:
        got = list(r.messages(['/clock', '/imu']))
        assert [tuple(m) for m in got] == _mcap_stream(tmp_path / 'bag', ['/clock', '/imu'])
    assert len(got) == 400 and [m.log_time_ns for m in got] == sorted(m.log_time_ns for m in got)


def test_row_extractors_match_rclpy(session: Path) -> None:
    """The recorded commands and odometry read straight from CDR equal their rclpy deserialization."""
    from walkassist_ros.bag import Reader
    from walkassist_ros.session.replay.compare import effort_key, odom_key, row_extractors

    extract = row_extractors()
    with Reader(session) as r:
        for m in r.messages(['/wheel_torque_cmd', '/odom']):
            key = effort_key if m.topic == '/wheel_torque_cmd' else odom_key
            assert extract[m.topic.lstrip('/')](m.data) == key(r.deserialize(m))


def test_refused_parameter_is_one_line_and_leaves_no_bag(session: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A parameter the controller refuses gives one line naming it, exit code 2, and no output bag."""
    from walkassist_ros.cli import main

    params = tmp_path / 'bad.yaml'
    params.write_text('/**:\n  ros__parameters:\n    guidance:\n      v_bar: -3.0\n', encoding='utf-8')
    assert main(['replay', str(session), '--params', str(params), '--out', str(tmp_path / 'out'), '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'guidance.v_bar' in err
    assert not (tmp_path / 'out').exists()


def test_a_sqlite3_copy_replays_alike_after_convert(session: Path, replayed, tmp_path: Path) -> None:  # noqa: ANN001
    """The session stored as a sqlite3 bag (rosbags), converted to MCAP, replays to the same messages."""
    from test_convert import to_sqlite

    from walkassist_ros.bag.convert import convert
    from walkassist_ros.session.replay import replay

    converted = convert(to_sqlite(session, tmp_path / 'db3'), tmp_path / 'converted')
    assert messages(converted.out) == messages(session)
    again = replay(converted.out, out=tmp_path / 'out')
    assert messages(again.out) == messages(replayed.out)
    assert again.identical
