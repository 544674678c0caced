"""The walkassist command and the node scripts on a table of bad inputs: one line, exit 2, no traceback.

Every case runs ``main()`` in this process in a thread joined with a timeout (none can
hang the suite), or a node script in a subprocess with a timeout. Each case asserts the
exit code 2, exactly one line on stderr that names the input (the option, the file or
the bag), and no traceback or internal error.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from walkassist_ros.cli import main

#: Longest wall time [s] one case may take before it counts as a hang.
CASE_TIMEOUT = 120.0

_HEAD = '/**:\n  ros__parameters:\n'

#: name -> text of the bad parameter files (bytes where the text is not UTF-8).
PARAM_FILES: dict[str, str | bytes] = {
    'scalar_section': _HEAD + '    robot: 5\n',
    'scalar_node': '/**: 5\n',
    'scalar_ros': '/**:\n  ros__parameters: 5\n',
    'list_number': _HEAD + '    robot:\n      mass: [1, 2]\n',
    'mixed_list': _HEAD + '    robot:\n      mass: [1, a]\n',
    'non_utf8': (_HEAD + '    robot:\n      mass: ').encode() + b'\xff\xfe\n',
    'top_list': '- 1\n- 2\n',
    'not_yaml': _HEAD + '    robot: {mass: 30\n',
    'plain_layout': 'robot:\n  mass: 30.0\n',
    'typo_key': _HEAD + '    guidance:\n      v_barr: 0.3\n',
    'unknown_section': _HEAD + '    foo:\n      bar: 1\n',
    'string_number': _HEAD + '    robot:\n      mass: heavy\n',
    'bool_number': _HEAD + '    robot:\n      mass: true\n',
    'nan': _HEAD + '    robot:\n      mass: .nan\n',
    'inf': _HEAD + '    robot:\n      mass: .inf\n',
    'negative': _HEAD + '    robot:\n      mass: -3.0\n',
    'tiny_mass': _HEAD + '    robot:\n      mass: 1.0e-300\n',
    'huge_torque': _HEAD + '    guidance:\n      torque_limit: 1.0e300\n',
    'period_tiny': _HEAD + '    guidance:\n      period: 1.0e-9\n',
    'period_huge': _HEAD + '    guidance:\n      period: 1.0e9\n',
    'mode_bad': _HEAD + '    mode: sideways\n',
    'mode_number': _HEAD + '    mode: 3\n',
    'iterations_float': _HEAD + '    guidance:\n      max_iterations: 1.5\n',
    'tf_search_string': _HEAD + '    guidance:\n      tf_search: abc\n',
    'tf_search_short': _HEAD + '    guidance:\n      tf_search: [1.0]\n',
    'tf_search_order': _HEAD + '    guidance:\n      tf_search: [3.0, 1.0]\n',
    'terrain_kind': _HEAD + '    terrain:\n      kind: mountain\n',
    'terrain_table_missing': _HEAD + '    terrain:\n      kind: table\n      file: nosuch.csv\n',
    'p_order': _HEAD + '    guidance:\n      p_min: 0.5\n      p_max: 0.2\n',
    'node_section_typo': 'mpc_controller:\n  ros__parameters:\n    speed_limitt: 1.0\n',
    'planner_goal_string': 'planner:\n  ros__parameters:\n    goal:\n      enabled: true\n      x: far\n',
    'index_eval_bad': _HEAD + '    guidance:\n      index_evaluation: bogus\n',
    'beta_open': _HEAD + '    guidance:\n      beta: 1.0\n',
    'gravity_zero': _HEAD + '    robot:\n      gravity: 0.0\n',
    'wheel_radius_huge': _HEAD + '    robot:\n      wheel_radius: 1.0e12\n',
}

#: (parameter file, a part of the expected message besides the file's path).
PARAM_CASES = [
    ('scalar_section', 'robot is a section'), ('scalar_node', 'not a ROS 2 parameter file'),
    ('scalar_ros', 'not a ROS 2 parameter file'), ('list_number', 'robot.mass'), ('mixed_list', 'parameter file'),
    ('non_utf8', 'not UTF-8'), ('top_list', 'not a ROS 2 parameter file'), ('not_yaml', 'not a ROS 2 parameter file'),
    ('plain_layout', 'ros__parameters'), ('typo_key', "'guidance.v_barr'"), ('unknown_section', "'foo.bar'"),
    ('string_number', 'robot.mass'), ('bool_number', 'robot.mass'), ('nan', 'robot.mass'), ('inf', 'robot.mass'),
    ('negative', 'robot.mass'), ('tiny_mass', 'robot.mass'), ('huge_torque', '1e+300'),
    ('period_tiny', 'guidance.period'), ('period_huge', 'guidance.period'), ('mode_bad', 'mode'),
    ('mode_number', 'mode'), ('iterations_float', 'max_iterations'), ('tf_search_string', 'tf_search'),
    ('tf_search_short', 'tf_search'), ('tf_search_order', 'tf_search'), ('terrain_kind', 'mountain'),
    ('terrain_table_missing', 'nosuch.csv'), ('p_order', 'p_min'), ('node_section_typo', "'speed_limitt'"),
    ('index_eval_bad', 'index_evaluation'), ('beta_open', 'beta'), ('gravity_zero', 'robot.gravity'),
    ('wheel_radius_huge', 'robot.wheel_radius'),
]


def _write(path: Path, content: str | bytes) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding='utf-8')
    return path


def _session_bag(path: Path) -> Path:
    """A small bag with the topics replay, play and plot need (a few messages each)."""
    from geometry_msgs.msg import PoseStamped, WrenchStamped
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import Imu, JointState

    from walkassist_ros.bag import Writer

    with Writer(path, chunk_size=300) as w:
        for topic, msgtype in (('/wheel_states', 'sensor_msgs/msg/JointState'),
                               ('/user_force', 'geometry_msgs/msg/WrenchStamped'),
                               ('/imu', 'sensor_msgs/msg/Imu'), ('/waypoints', 'nav_msgs/msg/Path')):
            w.add_topic(topic, msgtype)
        route = PathMsg()
        route.header.frame_id = 'odom'
        route.poses = [PoseStamped()]
        w.write_message('/waypoints', route, 1_000_000_000)
        for i in range(40):
            t = 1_000_000_000 + 5_000_000 * (i + 1)
            js = JointState(name=['wheel_right', 'wheel_left'], position=[0.0, 0.0], velocity=[0.0, 0.0],
                            effort=[0.0, 0.0])
            js.header.stamp.sec, js.header.stamp.nanosec = t // 10**9, t % 10**9
            w.write_message('/wheel_states', js, t)
            w.write_message('/user_force', WrenchStamped(), t)
            w.write_message('/imu', Imu(), t)
    return path


@pytest.fixture(scope='module')
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Every input the cases name: parameter files, bags good and bad, existing outputs."""
    root = tmp_path_factory.mktemp('bad_inputs')
    out: dict[str, Path] = {'root': root}
    for name, content in PARAM_FILES.items():
        out[name] = _write(root / f'{name}.yaml', content)
    out['dir'] = root / 'a_directory'
    out['dir'].mkdir()
    out['missing'] = root / 'nosuch'
    out['file'] = _write(root / 'plain.txt', 'a file\n')
    out['csv'] = _write(root / 'run.csv', 't\n0\n')
    out['figs'] = root / 'figs'
    out['figs'].mkdir()
    _write(out['figs'] / 'path.png', 'not really a png')
    out['bag'] = _session_bag(root / 'session')
    out['existing_bag'] = _session_bag(root / 'existing')
    out['text_mcap'] = _write(root / 'text.mcap', 'hello, not mcap')
    out['empty_mcap'] = _write(root / 'empty.mcap', b'')
    out['empty_bag'] = root / 'empty_bag'
    out['empty_bag'].mkdir()
    truncated = _session_bag(root / 'truncated')
    data = (truncated / 'truncated_0.mcap').read_bytes()
    (truncated / 'truncated_0.mcap').write_bytes(data[:len(data) // 2])
    (truncated / 'metadata.yaml').unlink()
    out['truncated'] = truncated
    for name, meta in {'meta_list': 'rosbag2_bagfile_information: [1, 2]\n',
                       'meta_topics': 'rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n'
                                      '  topics_with_message_count: 5\n',
                       'meta_version': 'rosbag2_bagfile_information:\n  version: nine\n',
                       'meta_count': 'rosbag2_bagfile_information:\n  version: 9\n  message_count: -1\n',
                       'meta_missing_file': 'rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n'
                                            '  relative_file_paths: [gone_0.mcap]\n'}.items():
        bag = _session_bag(root / name)
        _write(bag / 'metadata.yaml', meta)
        out[name] = bag
    bag = _session_bag(root / 'meta_bytes')
    (bag / 'metadata.yaml').write_bytes(b'rosbag2_bagfile_information:\n  version: \xff\n')
    out['meta_bytes'] = bag
    damaged = _session_bag(root / 'damaged')
    mcap = damaged / 'damaged_0.mcap'
    raw = bytearray(mcap.read_bytes())
    with mcap.open('rb') as fh:
        from mcap.reader import make_reader

        chunks = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    ci = chunks[len(chunks) // 2]
    raw[ci.chunk_start_offset + 9 + 40 + len(ci.compression) + ci.compressed_size // 2] ^= 0xFF  # its records
    mcap.write_bytes(bytes(raw))
    out['damaged'] = damaged
    out['recovered_taken'] = root / 'taken'
    out['recovered_taken'].mkdir()
    _write(out['recovered_taken'] / 'notes.txt', 'mine\n')
    return out


def _cases() -> list[Any]:
    cases: list[Any] = []

    def case(argv: list[str], needle: str, name: str) -> None:
        cases.append(pytest.param(argv, needle, id=name))

    for name, needle in PARAM_CASES:
        case(['sim', '--params', f'{{{name}}}'], needle, f'sim-params-{name}')
    for name in ('scalar_section', 'list_number', 'non_utf8', 'plain_layout', 'typo_key', 'huge_torque',
                 'period_tiny', 'period_huge', 'node_section_typo', 'planner_goal_string'):
        case(['walk', '--params', f'{{{name}}}', '--hardware', 'topics'], dict(PARAM_CASES + [(
            'planner_goal_string', 'goal.x')])[name], f'walk-params-{name}')
    case(['sim', '--params', '{planner_goal_string}'], 'goal.x', 'sim-params-planner_goal_string')
    case(['sim', '--params', '{dir}'], 'a_directory', 'sim-params-directory')
    case(['sim', '--params', '{missing}'], 'nosuch', 'sim-params-missing')
    for name in ('scalar_section', 'typo_key', 'period_tiny'):
        case(['bench', '--params', f'{{{name}}}', '--only', 'guidance'], dict(PARAM_CASES)[name],
             f'bench-params-{name}')
        case(['plot', '{bag}', '--out', '{root}/fig_' + name, '--params', f'{{{name}}}'], dict(PARAM_CASES)[name],
             f'plot-params-{name}')
    for name in ('scalar_section', 'typo_key', 'non_utf8', 'huge_torque', 'node_section_typo', 'mixed_list'):
        case(['replay', '{bag}', '--out', '{root}/rep_' + name, '--quiet', '--params', f'{{{name}}}'],
             dict(PARAM_CASES)[name], f'replay-params-{name}')
    # option values
    for argv, needle, name in [
        (['sim', '--seed', '-1'], '--seed', 'seed-negative'), (['sim', '--seed', '1.5'], '--seed', 'seed-float'),
        (['sim', '--seed', 'abc'], '--seed', 'seed-text'),
        (['sim', '--encoder-counts', '-5'], '--encoder-counts', 'counts-negative'),
        (['sim', '--accel-noise', 'nan'], '--accel-noise', 'accel-nan'),
        (['sim', '--accel-noise', '-1'], '--accel-noise', 'accel-negative'),
        (['sim', '--force-noise', '1'], '--force-noise', 'force-one'),
        (['sim', '--force-noise', 'nan'], '--force-noise', 'force-nan'),
        (['sim', '--force-noise', '-0.1'], '--force-noise', 'force-negative'),
        (['sim', '--start', '1,2'], '--start', 'start-two'), (['sim', '--start', 'a,b,c'], '--start', 'start-text'),
        (['sim', '--start', 'nan,0,0'], '--start', 'start-nan'),
        (['sim', '--start', '1e9,0,0'], '--start', 'start-far'),
        (['sim', '--start', '0,0,7'], '--start', 'start-theta'), (['sim', '--goal', ''], '--goal', 'goal-empty'),
        (['sim', '--goal', '1,2,3,4'], '--goal', 'goal-four'), (['sim', '--goal', 'inf,0,0'], '--goal', 'goal-inf'),
        (['sim', '--mode', 'sideways'], '--mode', 'mode-choice'), (['sim', '--scenario', 'nowhere'], '--scenario',
                                                                   'scenario-choice'),
        (['sim', '--unknown-flag'], '--unknown-flag', 'sim-unknown-flag'),
        (['walk', '--timeout', '-1'], '--timeout', 'timeout-negative'),
        (['walk', '--timeout', 'nan'], '--timeout', 'timeout-nan'),
        (['walk', '--timeout', '0'], '--timeout', 'timeout-zero'),
        (['walk', '--timeout', 'inf'], '--timeout', 'timeout-inf'),
        (['walk', '--timeout', 'abc'], '--timeout', 'timeout-text'),
        (['walk', '--goal', 'nan,1,1'], '--goal', 'walk-goal-nan'),
        (['walk', '--executor', 'bogus'], '--executor', 'walk-executor'),
        (['walk', '--hardware', 'x'], '--hardware', 'walk-hardware'),
        (['record', '--duration', '-1'], '--duration', 'duration-negative'),
        (['record', '--duration', 'nan'], '--duration', 'duration-nan'),
        (['record', '--duration', '0'], '--duration', 'duration-zero'),
        (['record', 'bad topic!!'], 'bad topic!!', 'record-bad-topic'), (['record', '1abc'], '1abc', 'record-digit'),
        (['record', ''], "''", 'record-empty-topic'),
        (['record', '--compression', 'gzip'], '--compression', 'record-compression'),
        (['replay', '{bag}', '--tolerance', 'nan'], '--tolerance', 'tolerance-nan'),
        (['replay', '{bag}', '--tolerance', '-1'], '--tolerance', 'tolerance-negative'),
        (['replay', '{bag}', '--transport', 'x'], '--transport', 'replay-transport'),
        (['replay', '{bag}', '--workers', '0'], '--workers', 'replay-workers-zero'),
        (['replay', '{bag}', '--cluster', 'host:8786'], '--cluster', 'replay-cluster-no-scheme'),
        (['replay', '{bag}', '--domains', '90-200'], '--domains', 'replay-domains-range'),
        (['replay', '{bag}', '--domains', 'x'], '--domains', 'replay-domains-text'),
        (['play', '{bag}', '--rate', '0'], '--rate', 'rate-zero'),
        (['play', '{bag}', '--rate', 'nan'], '--rate', 'rate-nan'),
        (['play', '{bag}', '--rate', '-1'], '--rate', 'rate-negative'),
        (['play', '{bag}', '--clock-rate', '0'], '--clock-rate', 'clock-rate-zero'),
        (['play', '{bag}', '--clock-rate', '-5'], '--clock-rate', 'clock-rate-negative'),
        (['play', '{bag}', '--clock-rate', 'nan'], '--clock-rate', 'clock-rate-nan'),
        (['bench', '--repeat', '0'], '--repeat', 'repeat-zero'), (['bench', '--repeat', '-1'], '--repeat',
                                                                  'repeat-negative'),
        (['bench', '--repeat', '1.5'], '--repeat', 'repeat-float'), (['bench', '--only', 'nosuch'], 'nosuch',
                                                                     'bench-only'),
        ([], 'command', 'no-command'), (['bogus'], 'bogus', 'unknown-command'), (['bag'], 'bag_command', 'bag-alone'),
        (['bag', 'info'], 'bag', 'bag-info-no-path'), (['plot', '{bag}'], '--out', 'plot-no-out'),
        (['bag', 'recover', '{damaged}', '--out', '{root}/x', '--in-place'], '--in-place', 'recover-out-in-place'),
        (['bag', 'recover', '{damaged}', '--keep-original'], '--keep-original', 'recover-keep-alone'),
    ]:
        case(argv, needle, f'option-{name}')
    # outputs
    for argv, needle, name in [
        (['sim', '--log', '{csv}'], 'run.csv', 'log-exists'), (['sim', '--log', '{dir}'], 'a_directory', 'log-dir'),
        (['sim', '--log', '{file}/x.csv'], 'plain.txt', 'log-under-file'),
        (['sim', '--plot', '{file}'], 'plain.txt', 'plot-is-file'), (['sim', '--plot', '{figs}'], 'path.png',
                                                                     'plot-has-figures'),
        (['sim', '--plot', '{file}/sub'], 'plain.txt', 'plot-under-file'),
        (['plot', '{bag}', '--out', '{figs}'], 'path.png', 'plot-out-has-figures'),
        (['plot', '{bag}', '--out', '{file}/x'], 'plain.txt', 'plot-out-under-file'),
        (['walk', '--record', '{existing_bag}'], 'existing', 'walk-record-exists'),
        (['replay', '{bag}', '--out', '{existing_bag}', '--quiet'], 'existing', 'replay-out-exists'),
        (['record', '-o', '{existing_bag}', '--duration', '1'], 'existing', 'record-output-exists'),
        (['bag', 'recover', '{damaged}', '--out', '{recovered_taken}'], 'taken', 'recover-out-exists'),
        (['bag', 'recover', '{damaged}', '--out', '{file}/x'], 'plain.txt', 'recover-out-under-file'),
        (['bag', 'convert', '{bag}', '--out', '{existing_bag}'], 'session', 'convert-not-sqlite'),
    ]:
        case(argv, needle, f'output-{name}')
    # bags
    for command in (['bag', 'info'], ['bag', 'check'], ['bag', 'recover'], ['replay'], ['play'], ['plot']):
        extra = ['--quiet'] if command[0] in ('replay', 'play', 'plot') else []
        if command == ['plot']:
            extra += ['--out', '{root}/plot_out']
        label = '-'.join(command)
        for bag, needle in (('missing', 'nosuch'), ('empty_bag', 'empty_bag'), ('text_mcap', 'text.mcap'),
                            ('empty_mcap', 'empty.mcap'), ('file', 'plain.txt')):
            case([*command, f'{{{bag}}}', *extra], needle, f'bag-{label}-{bag}')
    for bag in ('meta_list', 'meta_topics', 'meta_version', 'meta_count', 'meta_missing_file', 'meta_bytes'):
        case(['bag', 'info', f'{{{bag}}}'], bag, f'bag-info-{bag}')
        case(['replay', f'{{{bag}}}', '--quiet', '--out', '{root}/r_' + bag], bag, f'bag-replay-{bag}')
    case(['bag', 'info', '{truncated}'], 'walkassist bag recover', 'bag-info-truncated')
    case(['replay', '{truncated}', '--quiet'], 'truncated', 'bag-replay-truncated')
    case(['replay', '{damaged}', '--quiet', '--out', '{root}/dmg_rep'], 'damaged_0.mcap', 'bag-replay-damaged-chunk')
    case(['plot', '{damaged}', '--out', '{root}/dmg_fig', '--quiet'], 'damaged_0.mcap', 'bag-plot-damaged-chunk')
    return cases


CASES = _cases()


def _run(argv: list[str]) -> int:
    """main(argv) in a thread, joined with CASE_TIMEOUT (a hang fails the case instead of the suite)."""
    result: dict[str, Any] = {}

    def target() -> None:
        result['code'] = main(argv)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(CASE_TIMEOUT)
    assert not thread.is_alive(), f'{argv} did not finish within {CASE_TIMEOUT} s'
    return int(result['code'])


def test_the_table_is_large_enough() -> None:
    """At least 100 bad inputs over the command line (the node scripts come on top)."""
    assert len(CASES) >= 100


@pytest.mark.parametrize(('argv', 'needle'), CASES)
def test_bad_input_is_one_line_and_exit_2(files: dict[str, Path], capsys: pytest.CaptureFixture[str],
                                          argv: list[str], needle: str) -> None:
    """One line on stderr naming the input, exit code 2, no traceback."""
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in argv]
    code = _run(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    assert 'Traceback' not in err and 'internal error' not in err
    assert re.search(r'\b[A-Z]\w*(Error|Exception)\b', lines[0]) is None, lines[0]  # no Python error names
    assert needle.format(**{k: str(v) for k, v in files.items()}) in lines[0], lines[0]


def test_a_valid_ros_file_with_wildcard_and_node_sections_is_accepted(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """/** and mpc_controller sections together, as ROS reads them (the later section wins), 1.0e1 a number."""
    p = _write(tmp_path / 'p.yaml', _HEAD + '    guidance:\n      torque_limit: 1.0e1\n      v_bar: 0.2\n'
               'mpc_controller:\n  ros__parameters:\n    guidance:\n      v_bar: 0.3\n'
               'planner:\n  ros__parameters:\n    route:\n      max_length: 50.0\n')
    from walkassist_ros.session.paramfiles import load_config

    config = load_config(p)
    assert config.guidance.torque_limit == 10.0 and config.guidance.v_bar == 0.3
    assert main(['sim', '--params', str(p), '--json']) == 0
    assert '"goal_reached": true' in capsys.readouterr().out


_NODE_FILES = {
    'plain_layout': 'robot:\n  mass: 30.0\n',
    'non_utf8': (_HEAD + '    robot:\n      mass: ').encode() + b'\xff\n',
    'list_number': _HEAD + '    robot:\n      mass: [1, 2]\n',
    'negative': _HEAD + '    robot:\n      mass: -5.0\n',
    'string_number': _HEAD + '    robot:\n      mass: heavy\n',
}


@pytest.mark.parametrize(('node', 'name'), [
    ('mpc_controller', 'plain_layout'), ('mpc_controller', 'non_utf8'), ('mpc_controller', 'list_number'),
    ('mpc_controller', 'negative'), ('planner', 'string_number'), ('planner', 'plain_layout'),
    ('mock_hardware', 'negative'), ('mpc_controller', 'missing'),
])
def test_node_script_with_a_bad_params_file(tmp_path: Path, node: str, name: str) -> None:
    """A node script started with a bad --params-file: one line naming it, exit 2, no traceback."""
    path = tmp_path / f'{name}.yaml'
    if name != 'missing':
        _write(path, _NODE_FILES[name])
    proc = subprocess.run([sys.executable, '-m', f'walkassist_ros.nodes.{node}', '--ros-args', '--params-file',
                           str(path)], capture_output=True, text=True, timeout=CASE_TIMEOUT, env=dict(os.environ),
                          check=False)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    assert lines[0].startswith(f'{node}: error: cannot start:'), lines[0]
    assert str(path) in lines[0] or 'robot.mass' in lines[0], lines[0]


def test_recorder_script_with_a_bad_topic(tmp_path: Path) -> None:
    """The recorder node refuses an invalid topic name in one line, exit 2, and leaves no bag behind."""
    bag = tmp_path / 'rec'
    proc = subprocess.run([sys.executable, '-m', 'walkassist_ros.nodes.recorder', '--ros-args', '-p',
                           'topics:=[bad topic!!]', '-p', f'output:={bag}'], capture_output=True, text=True,
                          timeout=CASE_TIMEOUT, env=dict(os.environ), check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "'bad topic!!'" in proc.stderr and not bag.exists()


def test_unexpected_error_is_one_line_with_the_hint(monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """An unexpected exception: one line with --verbose for the traceback, exit 1; with --verbose the traceback."""
    import walkassist_ros.cli.sim as cli

    def broken(*_: Any, **__: Any) -> Any:
        raise KeyError('surprise')

    monkeypatch.setattr(cli, 'run_walk', broken)
    assert main(['sim']) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["walkassist: internal error: KeyError: 'surprise' (--verbose for the traceback)"]
    assert main(['sim', '--verbose']) == 1
    err = capsys.readouterr().err
    assert 'Traceback' in err and err.strip().splitlines()[-1] == "walkassist: internal error: KeyError: 'surprise'"
