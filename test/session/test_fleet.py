"""Fleet replay: every (bag, parameter file) pair on a process pool, a Dask LocalCluster, or one at a time, alike."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

#: The ROS_DOMAIN_IDs the fleet's workers claim in these tests (this test file's own range).
DOMAINS = range(70, 80)
#: Walk time of each recorded session, s (short: the tests replay them several times).
SESSION_S = 1.0


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    from walkassist_ros.bag import Reader

    with Reader(path) as r:
        return [(m.topic, m.log_time_ns, m.data) for m in r.messages()]


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two short recorded graph sessions: S-shaped and turn-around, SESSION_S s each."""
    from walkassist_ros.session.record import record_session

    root = tmp_path_factory.mktemp('bags')
    return [record_session(root / name, name, until=SESSION_S) for name in ('s_shape', 'turn_around')]


@pytest.fixture(scope='module')
def params(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two controller parameter files that change the commands (slower reference speeds)."""
    root = tmp_path_factory.mktemp('params')
    out = []
    for name, v in (('slow', 0.1), ('slower', 0.05)):
        p = root / f'{name}.yaml'
        p.write_text(f'/**:\n  ros__parameters:\n    guidance:\n      v_bar: {v}\n', encoding='utf-8')
        out.append(p)
    return out


@pytest.fixture(scope='module')
def pool() -> Iterator[Any]:
    """The fleet's process pool, 2 workers."""
    from walkassist_ros.session.fleet import process_pool

    ex = process_pool(2)
    try:
        yield ex
    finally:
        ex.shutdown()


@pytest.fixture(scope='module')
def cluster() -> Iterator[Any]:
    """A Dask LocalCluster of 2 worker processes on 127.0.0.1 (no dashboard) and its client."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None) as lc, Client(lc) as client:
        yield lc, client


@pytest.fixture(scope='module')
def on_pool(bags: list[Path], params: list[Path], pool: Any, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The fleet replayed on the process pool, the replayed bags kept."""
    from walkassist_ros.session.fleet import run_fleet

    return run_fleet(bags, params, executor=pool, out_dir=tmp_path_factory.mktemp('pool'), domains=DOMAINS)


def test_pool_dask_and_one_at_a_time_agree(bags: list[Path], params: list[Path], on_pool: Any, cluster: Any,
                                           tmp_path: Path) -> None:
    """Each pair gives the same row and the same replayed bytes on the pool, on Dask and by plain replay()."""
    from walkassist_ros.session.fleet import run_fleet
    from walkassist_ros.session.replay import replay

    _, client = cluster
    on_dask = run_fleet(bags, params, executor=client.get_executor(pure=False), out_dir=tmp_path / 'dask',
                        domains=DOMAINS)
    assert len(on_pool.rows) == len(on_dask.rows) == 4 and not on_pool.failed and not on_dask.failed
    for k, (a, b) in enumerate(zip(on_pool.rows, on_dask.rows)):
        bag, par = bags[k // 2], params[k % 2]
        assert (a.bag, a.params) == (b.bag, b.params) == (str(bag), str(par))
        assert a.outcome() == b.outcome()
        plain = replay(bag, par, tmp_path / f'plain_{k}')
        cmd = plain.comparison('wheel_torque_cmd')
        assert cmd is not None and cmd.recorded > 150
        assert (a.commands, a.commands_differ, a.max_diff_nm) == (cmd.recorded, cmd.diverged, cmd.max_diff)
        assert a.commands_differ > 0 and a.max_diff_nm > 0.0  # the parameter files change the commands
        assert a.session_s == plain.sim_duration and a.identical is plain.identical is False
        assert a.final_error_m is not None and a.final_error_m > 0.5 and a.user_energy_j is not None
        assert _messages(Path(a.out)) == _messages(Path(b.out)) == _messages(plain.out)
    assert {r.domain_id for r in on_pool.rows + on_dask.rows} <= set(DOMAINS)


def test_over_dds_each_worker_on_its_domain(bags: list[Path], params: list[Path], on_pool: Any, pool: Any) -> None:
    """With the topics transport (the inputs over DDS) two workers at once give the rows of the direct one."""
    from walkassist_ros.session.fleet import run_fleet

    over_dds = run_fleet(bags, params, executor=pool, domains=DOMAINS, transport='topics')
    assert not over_dds.failed
    assert [r.outcome() for r in over_dds.rows] == [r.outcome() for r in on_pool.rows]
    assert {r.domain_id for r in over_dds.rows} <= set(DOMAINS)


def test_a_corrupt_bag_and_a_bad_parameter_file_are_rows(bags: list[Path], params: list[Path], on_pool: Any,
                                                         pool: Any, tmp_path: Path) -> None:
    """A corrupt bag and a refused parameter file fail in their rows with their error; the other pairs still run."""
    from walkassist_ros.session.fleet import run_fleet

    corrupt = tmp_path / 'corrupt.mcap'
    corrupt.write_bytes(b'\x89MCAP0\r\n' + os.urandom(64))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    guidance:\n      v_bar: -3.0\n', encoding='utf-8')
    result = run_fleet([bags[0], corrupt, bags[1]], [params[0], bad], executor=pool, domains=DOMAINS)
    assert len(result.rows) == 6 and [r.index for r in result.rows] == list(range(6))
    by_pair = {(Path(r.bag).name, Path(r.params).name): r for r in result.rows}
    for name in ('corrupt.mcap',):
        for p in (params[0].name, 'bad.yaml'):
            row = by_pair[(name, p)]
            assert not row.ok and row.error.startswith('ReaderError') and 'corrupt.mcap' in row.error
            assert row.commands is row.max_diff_nm is row.session_s is row.final_error_m is None
    for bag in bags:
        row = by_pair[(bag.name, 'bad.yaml')]
        assert not row.ok and 'ParameterError' in row.error and 'v_bar' in row.error
        good = by_pair[(bag.name, params[0].name)]
        assert good.ok and good.outcome() == next(r for r in on_pool.rows
                                                  if (r.bag, r.params) == (good.bag, good.params)).outcome()
    assert len(result.failed) == 4
    assert 'FAILED ReaderError' in result.format() and '6 pairs (4 failed)' in result.format()


def test_summary_csv_json_and_plot(on_pool: Any, tmp_path: Path) -> None:
    """summary.csv and summary.json hold every row's columns; distribution.png is a PNG."""
    from walkassist_ros.session.fleet import COLUMNS, read_summary_csv

    written = on_pool.write(tmp_path / 'summary')
    assert [p.name for p in written] == ['summary.csv', 'summary.json', 'distribution.png']
    rows = read_summary_csv(written[0])
    assert len(rows) == 4 and list(rows[0]) == list(COLUMNS)
    for text, row in zip(rows, on_pool.rows):
        assert text['bag'] == row.bag and text['params'] == row.params and text['ok'] == 'True'
        assert int(text['commands_differ']) == row.commands_differ and float(text['max_diff_nm']) == row.max_diff_nm
        assert float(text['final_error_m']) == row.final_error_m and float(text['user_energy_j']) == row.user_energy_j
    doc = json.loads(written[1].read_text(encoding='utf-8'))
    assert doc['pairs'] == 4 and doc['failed'] == 0
    assert doc['rows'] == [r.row() for r in on_pool.rows]
    assert written[2].read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_claimed_domains_are_exclusive_on_a_machine() -> None:
    """A held ROS_DOMAIN_ID is not handed out again until released; none free within the wait is an error."""
    from walkassist_ros.session.fleet_domains import claim_domain
    from walkassist_ros.session.replay import ReplayError

    with claim_domain(DOMAINS) as first:
        with claim_domain(DOMAINS) as second:
            assert first != second and {first, second} <= set(DOMAINS)
        with pytest.raises(ReplayError, match='no free ROS_DOMAIN_ID in 7'):
            with claim_domain([first], wait=0.1):
                pass
    with claim_domain([first], wait=0.1) as again:
        assert again == first


def test_the_task_sets_the_domain_before_the_replay(bags: list[Path], monkeypatch: pytest.MonkeyPatch) -> None:
    """The replay runs with the claimed ROS_DOMAIN_ID and loopback-only discovery; the old values come back."""
    from walkassist_ros.session import fleet

    seen: dict[str, str | None] = {}

    def spy(*args: Any, **kwargs: Any) -> Any:
        seen.update({k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
        raise RuntimeError('spy')

    monkeypatch.setattr('walkassist_ros.session.replay.replay', spy)
    monkeypatch.setenv('ROS_DOMAIN_ID', '0')
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    row = fleet.run_pair(fleet.PairTask(index=0, bag=str(bags[0]), params=None, out=None, domains=(77,)))
    assert not row.ok and row.error == 'RuntimeError: spy' and row.domain_id == 77
    assert seen == {'ROS_DOMAIN_ID': '77', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    assert os.environ['ROS_DOMAIN_ID'] == '0' and os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'


def test_progress_bar() -> None:
    """The progress bar is plain text: filled cells, then the pairs done of all."""
    from walkassist_ros.session.fleet import progress_bar

    assert progress_bar(5, 20) == '[#####...............] 5/20 pairs'
    assert progress_bar(0, 3, width=6) == '[......] 0/3 pairs'
    assert progress_bar(3, 3, width=6) == '[######] 3/3 pairs'


def test_unreachable_cluster_is_a_clear_error() -> None:
    """A scheduler address nobody listens on is a ReplayError naming it."""
    from walkassist_ros.session.fleet import cluster_executor
    from walkassist_ros.session.replay import ReplayError

    with pytest.raises(ReplayError, match=r'cannot reach the Dask scheduler at tcp://127\.0\.0\.1:9'):
        with cluster_executor('tcp://127.0.0.1:9', timeout=1.0):
            pass


def test_cli_round_trip(bags: list[Path], params: list[Path], on_pool: Any, cluster: Any, tmp_path: Path,
                        capsys: pytest.CaptureFixture[str]) -> None:
    """The command `walkassist replay BAG... --params A --params B`: the table, bar, files; a failed pair exits 1."""
    from walkassist_ros.cli.commands import main
    from walkassist_ros.session.fleet import read_summary_csv

    argv = ['replay', *map(str, bags), '--params', str(params[0]), '--params', str(params[1]),
            '--domains', '70-79']
    assert main([*argv, '--workers', '2', '--summary', str(tmp_path / 's')]) == 0
    out, err = capsys.readouterr()
    assert '4 pairs (0 failed)' in out and 'process pool of 2' in out and 'slower.yaml' in out
    assert '[####################] 4/4 pairs' in err
    rows = read_summary_csv(tmp_path / 's' / 'summary.csv')
    assert [(r['bag'], r['params'], int(r['commands_differ'])) for r in rows] == \
        [(r.bag, r.params, r.commands_differ) for r in on_pool.rows]
    assert (tmp_path / 's' / 'distribution.png').is_file()

    lc, _ = cluster
    corrupt = tmp_path / 'corrupt.mcap'
    corrupt.write_bytes(b'not a bag')
    assert main(['replay', str(bags[0]), str(corrupt), '--params', str(params[0]), '--domains', '70-79',
                 '--cluster', lc.scheduler_address, '--json', '--quiet']) == 1
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert doc['pairs'] == 2 and doc['failed'] == 1 and doc['executor'].startswith('Dask cluster tcp://127.0.0.1:')
    assert doc['rows'][0]['ok'] and doc['rows'][0]['commands_differ'] == on_pool.rows[0].commands_differ
    assert not doc['rows'][1]['ok'] and 'not an MCAP file' in doc['rows'][1]['error'] and err == ''

    assert main([*argv, '--workers', '2', '--summary', str(tmp_path / 's'), '--quiet']) == 2
    assert 'pass --overwrite' in capsys.readouterr().err
    assert main(['replay', str(bags[0]), '--domains', '90-200']) == 2
    assert 'FIRST-LAST' in capsys.readouterr().err


def test_default_domains_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """$WALKASSIST_FLEET_DOMAINS sets the default range; a malformed one is an error naming the variable."""
    from walkassist_ros.session.fleet_domains import DEFAULT_DOMAINS, default_domains
    from walkassist_ros.session.replay import ReplayError

    monkeypatch.delenv('WALKASSIST_FLEET_DOMAINS', raising=False)
    assert default_domains() == DEFAULT_DOMAINS == tuple(range(1, 102))
    monkeypatch.setenv('WALKASSIST_FLEET_DOMAINS', '70-73')
    assert default_domains() == (70, 71, 72, 73)
    monkeypatch.setenv('WALKASSIST_FLEET_DOMAINS', '70-300')
    with pytest.raises(ReplayError, match='WALKASSIST_FLEET_DOMAINS: domains must be FIRST-LAST'):
        default_domains()


def test_tasks_carry_absolute_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every pair is a task, bag-major, with absolute paths (a Dask worker has its own working directory)."""
    from walkassist_ros.session.fleet import fleet_tasks

    monkeypatch.chdir(tmp_path)
    tasks = fleet_tasks(['s1', 'runs/s2.mcap'], [None, 'p.yaml'], 'out', domains=DOMAINS, tolerance=1e-3)
    assert [(t.index, t.bag, t.params, t.out) for t in tasks] == [
        (0, str(tmp_path / 's1'), None, str(tmp_path / 'out' / '0000_s1_recorded')),
        (1, str(tmp_path / 's1'), str(tmp_path / 'p.yaml'), str(tmp_path / 'out' / '0001_s1_p')),
        (2, str(tmp_path / 'runs' / 's2.mcap'), None, str(tmp_path / 'out' / '0002_s2_recorded')),
        (3, str(tmp_path / 'runs' / 's2.mcap'), str(tmp_path / 'p.yaml'), str(tmp_path / 'out' / '0003_s2_p'))]
    assert all(t.options == {'tolerance': 1e-3} and t.domains == tuple(DOMAINS) and t.quiet for t in tasks)
    assert fleet_tasks(['s1'], [], None)[0].out is None
