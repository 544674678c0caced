"""The ``walkassist`` command: simulate a guided walk, benchmark the guidance."""

from __future__ import annotations

import argparse
import csv
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from walkassist_ros.control.errors import ControlError
from walkassist_ros.control.params import Config, Mode, load_config
from walkassist_ros.sim.walk import LOG_COLUMNS, PAPER, SCENARIOS, SimOptions, SimResult, run_walk

__all__ = ['main']

log = logging.getLogger('walkassist')


def _config(args: argparse.Namespace) -> Config:
    config = load_config(args.params)
    if getattr(args, 'mode', None):
        config = config.replace(mode=Mode(args.mode))
    return config


def _fmt(value: Any, unit: str = '', digits: int = 3) -> str:
    if value is None:
        return '-'
    if isinstance(value, float):
        if value != 0 and (abs(value) < 1e-2 or abs(value) >= 1e4):
            return f'{value:.{digits}g}{unit}' if abs(value) >= 1e4 else f'{value:.2e}{unit}'
        return f'{value:.{digits}f}{unit}'
    return f'{value}{unit}'


def result_table(result: SimResult) -> str:
    """Our figures beside the paper's (Section VII), as text."""
    paper = PAPER.get(result.scenario, {})
    err = result.final_error
    pe = paper.get('final_error') or (None, None, None)
    rows = [
        ('waypoints before the goal', len(result.path.waypoints) - 1, paper.get('waypoints'), ''),
        ('goal reached', result.goal_reached, True, ''),
        ('final error x', abs(err['x']), pe[0], ' m'),
        ('final error y', abs(err['y']), pe[1], ' m'),
        ('final error theta', abs(err['theta']), pe[2], ' rad'),
        ('duration', result.duration, None, ' s'),
        ('mean speed', result.mean_speed, paper.get('mean_speed'), ' m/s'),
        ('max turn rate', result.max_turn_rate, paper.get('max_turn_rate'), ' rad/s'),
        ('user energy', result.user_energy, paper.get('user_energy') if result.mode == 'active' else
         paper.get('user_energy_brakes_only'), ' J'),
        ('user energy, brakes only', result.user_energy_brakes_only, paper.get('user_energy_brakes_only'), ' J'),
        ('m g (z_end - z_start)', result.gravity_energy,
         (paper['user_energy_brakes_only'] - paper['user_energy']) if paper.get('user_energy') else None, ' J'),
        ('min brake gain K', result.min_gain, None, ' N m s/rad'),
        ('MPC step p50', result.mpc_step_ms['p50'], 0.2, ' ms'),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [f'walkassist sim: {result.scenario}, {result.mode} mode: {result.message}',
             f'{"":{width}}  {"ours":>14}  {"paper":>14}']
    for name, ours, theirs, unit in rows:
        lines.append(f'{name:{width}}  {_fmt(ours, unit):>14}  {_fmt(theirs, unit):>14}')
    return '\n'.join(lines)


def write_log(result: SimResult, path: Path) -> None:
    """The plant's time series as CSV with a header row (t,x,y,z,theta,v,omega,tau_r,tau_l,K_r,K_l,F)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open('w', newline='', encoding='utf-8') as fh:
        w = csv.writer(fh)
        w.writerow(LOG_COLUMNS)
        cols = [result.log[c] for c in LOG_COLUMNS]
        for row in zip(*cols):
            w.writerow([f'{v:.9g}' for v in row])


def cmd_sim(args: argparse.Namespace) -> int:
    """Simulate a guided walk and print the result table or JSON."""
    config = _config(args)
    opts = SimOptions(force_noise=args.force_noise, seed=args.seed, encoder_counts=args.encoder_counts,
                      accel_noise=args.accel_noise)
    result = run_walk(args.scenario, config, opts)
    if args.log:
        write_log(result, Path(args.log))
    if args.plot:
        from walkassist_ros.control.terrain import terrain_from_config
        from walkassist_ros.sim.plots import write_figures

        terrain = terrain_from_config(config.terrain, config.base_dir)
        files = write_figures(result.log, Path(args.plot), waypoints=[(w.x, w.y, w.theta) for w in result.path.waypoints],
                              height=terrain.height, path_xy=result.path.sample(0.05),
                              title=f'{result.scenario}, {result.mode} mode')
        if not args.json:
            print('figures: ' + ', '.join(str(f) for f in files))
    if args.json:
        print(json.dumps(result.summary(), default=_json_default))
    else:
        print(result_table(result))
        if args.log:
            print(f'time series: {args.log}')
    return 0 if (result.goal_reached or config.mode is Mode.PASSIVE) else 1


def _json_default(o: object) -> Any:
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, np.generic):
        return o.item()
    msg = f'not JSON serialisable: {type(o).__name__}'
    raise TypeError(msg)


def cmd_bench(args: argparse.Namespace) -> int:
    """Run the benchmarks (walkassist_ros/bench.py) and print JSON."""
    from walkassist_ros.bench import SECTIONS, run_bench

    sections = args.only.split(',') if args.only else list(SECTIONS)
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        print(f'walkassist: error: unknown bench section(s) {", ".join(unknown)}; choose from {", ".join(SECTIONS)}',
              file=sys.stderr)
        return 2
    out = run_bench(_config(args), sections, args.repeat)
    print(json.dumps(out, indent=2, default=_json_default))
    return 1 if any(isinstance(v, dict) and 'error' in v for v in out.values()) else 0


def cmd_walk(args: argparse.Namespace) -> int:
    """Run the node graph (planner, mpc_controller, mock_hardware) in one process; print the table or JSON."""
    from walkassist_ros.nodes.graph import result_table as graph_table
    from walkassist_ros.nodes.graph import run_graph

    config = _config(args)
    if args.record and Path(args.record).exists() and not args.overwrite:
        print(f'walkassist: error: {args.record} exists; pass --overwrite to replace it', file=sys.stderr)
        return 2
    result = run_graph(args.scenario, config, real_time=args.real_time, executor=args.executor,
                       timeout=args.timeout, record=args.record, record_overwrite=args.overwrite,
                       hardware=args.hardware)
    sim = None if args.no_compare else run_walk(args.scenario, config)
    if args.json:
        out = result.summary()
        if sim is not None:
            out['walkassist_sim'] = sim.summary()
        print(json.dumps(out, default=_json_default))
    else:
        print(graph_table(result, sim))
    return 0 if result.goal_reached else 1


def _usage_error(text: str) -> int:
    print(f'walkassist: error: {text}', file=sys.stderr)
    return 2


def _bag_error(err: Exception) -> int:
    print(f'walkassist: error: {err}', file=sys.stderr)
    return 2


def cmd_bag_info(args: argparse.Namespace) -> int:
    """Print a bag's topics, types, counts, duration and rates (with --check: read and verify everything)."""
    from walkassist_ros.bag import BagError, format_info, info

    try:
        print(format_info(info(args.bag)))
    except BagError as err:
        if not args.check:
            return _bag_error(err)
        print(f'walkassist: error: {err}', file=sys.stderr)
        return cmd_bag_check(args) or 2
    return cmd_bag_check(args) if args.check else 0


def cmd_bag_check(args: argparse.Namespace) -> int:
    """Read every chunk and message of a bag; verify CRCs, sizes, indexes and metadata.yaml. Exit 1 if damaged."""
    from walkassist_ros.bag import BagError
    from walkassist_ros.bag.check import check_bag

    try:
        report = check_bag(args.bag)
    except BagError as err:
        return _bag_error(err)
    print(report.format())
    return 0 if report.healthy else 1


def cmd_bag_recover(args: argparse.Namespace) -> int:
    """Repair a damaged or unfinished bag: every intact chunk into a new bag (or in place)."""
    from walkassist_ros.bag import BagError, recover

    def progress(done: int, total: int) -> None:
        if total and sys.stderr.isatty():
            print(f'\rrecovering: {done}/{total} messages', end='' if done < total else '\n', file=sys.stderr)

    if args.out is not None and args.in_place:
        return _usage_error('--out and --in-place exclude each other')
    try:
        result = recover(args.bag, progress=progress, in_place=args.in_place, out=args.out,
                         overwrite=args.overwrite, keep_original=args.keep_original)
    except BagError as err:
        return _bag_error(err)
    print(result.summary())
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    """Record topics to a bag until Ctrl-C (or --duration)."""
    from walkassist_ros.bag import BagError
    from walkassist_ros.nodes.recorder import record

    try:
        result = record(args.output, args.topics, overwrite=args.overwrite, use_sim_time=args.use_sim_time,
                        duration=args.duration, compression='' if args.compression == 'none' else args.compression)
    except BagError as err:
        return _bag_error(err)
    print(f'recorded {result.messages} messages on {len(result.topics)} topics to {result.path}')
    return 0


def _progress(what: str) -> Any:
    """A progress reporter for long work: a line updated in place on a TTY, else every 10 % on stderr."""
    state = {'last': -1}
    tty = sys.stderr.isatty()

    def report(done: int, total: int) -> None:
        pct = 100 * done // total if total else 100
        if tty:
            if pct != state['last']:
                end = '\n' if done >= total else ''
                print(f'\r{what}: {pct:3d} % ({done}/{total} messages)', end=end, file=sys.stderr, flush=True)
        elif pct // 10 != state['last'] // 10 or (done >= total and state['last'] != 100):
            print(f'{what}: {pct} % ({done}/{total} messages)', file=sys.stderr, flush=True)
        state['last'] = pct
    return report


def cmd_replay(args: argparse.Namespace) -> int:
    """Replay a recorded session through the mpc_controller node; write a bag; compare the commands."""
    from walkassist_ros.bag import BagError
    from walkassist_ros.bag.replay import replay

    try:
        result = replay(args.bag, args.params, args.out, overwrite=args.overwrite, transport=args.transport,
                        tolerance=args.tolerance, progress=None if args.quiet else _progress('replay'),
                        quiet=not args.verbose, order=args.order)
    except (BagError, ControlError) as err:
        return _bag_error(err)
    if args.json:
        out = {'bag': str(result.bag), 'out': str(result.out), 'transport': result.transport, 'order': result.order,
               'inputs': result.inputs, 'outputs': result.outputs, 'session_s': result.sim_duration,
               'wall_s': result.wall_time, 'real_time_factor': result.real_time_factor,
               'identical': result.identical, 'parameters': result.parameter_sources,
               'comparison': [vars(c) for c in result.comparisons]}
        print(json.dumps(out, default=_json_default))
    else:
        print(result.format())
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    """Publish a bag's topics at their recorded pace (x --rate), optionally with /clock."""
    from walkassist_ros.bag import BagError
    from walkassist_ros.bag.play import play

    if not args.rate > 0:
        print(f'walkassist: error: --rate must be > 0, got {args.rate}', file=sys.stderr)
        return 2
    try:
        result = play(args.bag, rate=args.rate, topics=args.topics or None, clock=args.clock,
                      clock_rate=args.clock_rate, progress=None if args.quiet else _progress('play'))
    except BagError as err:
        return _bag_error(err)
    print(result.format())
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Draw the figures of walkassist sim --plot from a recorded session (and a second one over it)."""
    from walkassist_ros.bag import BagError
    from walkassist_ros.bag.plot import plot_bag

    try:
        config = load_config(args.params)
        files, main, other = plot_bag(args.bag, args.out, compare=args.compare, config=config,
                                      progress=None if args.quiet else _progress('plot'))
    except (BagError, ControlError) as err:
        return _bag_error(err)
    except RuntimeError as err:  # matplotlib missing
        return _bag_error(err)
    print(f'figures ({main.duration:.2f} s, pose from {main.pose_source}'
          + (f'; compared with {args.compare}' if other is not None else '') + '): '
          + ', '.join(str(f) for f in files))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``walkassist``."""
    parser = argparse.ArgumentParser(prog='walkassist', description=__doc__)
    parser.add_argument('-v', '--verbose', action='store_true', help='log debug messages')
    sub = parser.add_subparsers(dest='command', required=True)

    sim = sub.add_parser('sim', help='simulate a guided walk (the paper\'s Section VII)')
    sim.add_argument('--scenario', choices=sorted(SCENARIOS), default='s_shape')
    sim.add_argument('--mode', choices=[m.value for m in Mode], default=None,
                     help='active (brakes + gravity compensation) or passive (brakes only); default from --params')
    sim.add_argument('--params', type=Path, default=None, help='parameter YAML (default: config/walkassist.yaml)')
    sim.add_argument('--force-noise', type=float, default=0.0, metavar='FRACTION',
                     help='force sensor noise, uniform within this fraction of F, drawn each period')
    sim.add_argument('--seed', type=int, default=0)
    sim.add_argument('--encoder-counts', type=int, default=0, help='encoder counts per wheel revolution (0: ideal)')
    sim.add_argument('--accel-noise', type=float, default=0.0, help='accelerometer noise, m/s^2 per axis')
    sim.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    sim.add_argument('--plot', type=Path, default=None, metavar='DIR', help='write PNG figures like Figs. 5-10')
    sim.add_argument('--log', type=Path, default=None, metavar='FILE', help='write the time series as CSV')
    sim.set_defaults(func=cmd_sim)

    walk = sub.add_parser('walk', help='the ROS 2 node graph with the mock hardware on a scenario (one process)')
    walk.add_argument('--scenario', choices=sorted(SCENARIOS), default='s_shape')
    walk.add_argument('--mode', choices=[m.value for m in Mode], default=None)
    walk.add_argument('--params', type=Path, default=None, help='parameter YAML (default: config/walkassist.yaml)')
    walk.add_argument('--real-time', action='store_true', help='run at wall-clock pace (default: simulated time)')
    walk.add_argument('--executor', choices=('events', 'single', 'multi'), default='events',
                      help='rclpy executor of the graph (default: %(default)s, the fastest here)')
    walk.add_argument('--timeout', type=float, default=600.0, help='wall-clock limit, s')
    walk.add_argument('--no-compare', action='store_true', help='do not run walkassist sim beside it')
    walk.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    walk.add_argument('--hardware', choices=('can', 'topics'), default='can',
                      help='can: the real CAN driver and sensor nodes against the mock on a virtual CAN bus '
                           '(default); topics: the mock stands in for the drivers at topic level (faster)')
    walk.add_argument('--record', default=None, metavar='BAG', help='record the session to this bag directory')
    walk.add_argument('--overwrite', action='store_true', help='replace an existing bag at --record')
    walk.set_defaults(func=cmd_walk)

    bench = sub.add_parser('bench', help='benchmark the guidance step and closed-loop runs (JSON)')
    bench.add_argument('--params', type=Path, default=None)
    bench.add_argument('--repeat', type=int, default=3, help='closed-loop runs per scenario')
    bench.add_argument('--only', default='', metavar='SECTIONS',
                       help='comma-separated: guidance, latency, graph, can, can_latency, graph_can, bag, replay (default: all)')
    bench.set_defaults(func=cmd_bench, mode=None)

    bag = sub.add_parser('bag', help='inspect and repair rosbag2 (MCAP) bags')
    bag_sub = bag.add_subparsers(dest='bag_command', required=True)
    bag_info = bag_sub.add_parser('info', help='topics, types, counts, duration and rates of a bag')
    bag_info.add_argument('bag', type=Path, help='bag directory or .mcap file')
    bag_info.set_defaults(func=cmd_bag_info)
    bag_info.add_argument('--check', action='store_true',
                          help='also read every chunk and message and verify them (as bag check)')
    bag_check = bag_sub.add_parser('check', help='read every chunk and message; verify CRCs, sizes and indexes')
    bag_check.add_argument('bag', type=Path, help='bag directory or .mcap file')
    bag_check.set_defaults(func=cmd_bag_check)
    bag_recover = bag_sub.add_parser('recover', help='repair a damaged or unfinished bag (keeps every intact chunk)')
    bag_recover.add_argument('bag', type=Path, help='bag directory or .mcap file')
    bag_recover.add_argument('--out', type=Path, default=None, metavar='DIR',
                             help='the repaired bag (default: BAG_recovered beside BAG)')
    bag_recover.add_argument('--overwrite', action='store_true', help='replace an existing --out bag')
    bag_recover.add_argument('--in-place', action='store_true', help="put the repaired file in the original's place")
    bag_recover.add_argument('--keep-original', action='store_true',
                             help='with --in-place: keep the old file as *.mcap.orig')
    bag_recover.set_defaults(func=cmd_bag_recover)

    rec = sub.add_parser('record', help='record topics to a rosbag2-compatible MCAP bag until Ctrl-C')
    rec.add_argument('-o', '--output', type=Path, default=None,
                     help='bag directory (default: walkassist_<date>-<time>)')
    rec.add_argument('topics', nargs='*', help='topics (default: every walker topic, /diagnostics and /clock)')
    rec.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    rec.add_argument('--use-sim-time', action='store_true', help='stamp messages with /clock time')
    rec.add_argument('--duration', type=float, default=None, metavar='S', help='stop after S seconds')
    rec.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd', help='chunk compression')
    rec.set_defaults(func=cmd_record)

    rep = sub.add_parser('replay', help='replay a recorded session through the mpc_controller node; compare')
    rep.add_argument('bag', type=Path, help='bag directory or .mcap file (recorded inputs: wheel_states, '
                     'user_force, imu, waypoints)')
    rep.add_argument('--params', type=Path, default=None, metavar='YAML',
                     help='controller parameters (ROS 2 parameter file; overrides what the bag recorded)')
    rep.add_argument('--out', type=Path, default=None, metavar='BAG', help='output bag (default: BAG_replay)')
    rep.add_argument('--overwrite', action='store_true', help='replace an existing output bag')
    rep.add_argument('--transport', choices=('direct', 'topics'), default='direct',
                     help='hand the inputs to the subscriptions directly (fastest) or over DDS (lock-step)')
    rep.add_argument('--order', choices=('auto', 'contract', 'recorded'), default='auto',
                     help="inputs of one instant (equal log times) in the contract's order (as the topic-level "
                     'mock publishes them) or as recorded (independent publishers: the CAN nodes, the robot); '
                     'auto: contract for a session of the topic-level mock, else recorded')
    rep.add_argument('--tolerance', type=float, default=1e-6, help='difference still counted as equal')
    rep.add_argument('--quiet', action='store_true', help='no progress on stderr')
    rep.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    rep.set_defaults(func=cmd_replay)

    ply = sub.add_parser('play', help="publish a bag's topics at their recorded pace (live replay)")
    ply.add_argument('bag', type=Path, help='bag directory or .mcap file')
    ply.add_argument('--rate', type=float, default=1.0, metavar='FACTOR', help='pace factor (2: twice as fast)')
    ply.add_argument('--topics', nargs='+', default=None, metavar='TOPIC', help='only these topics (bag names)')
    ply.add_argument('--clock', action='store_true', help='publish /clock with the bag time (for use_sim_time)')
    ply.add_argument('--clock-rate', type=float, default=100.0, metavar='HZ', help='/clock rate in bag time')
    ply.add_argument('--quiet', action='store_true', help='no progress on stderr')
    ply.set_defaults(func=cmd_play)

    plt = sub.add_parser('plot', help='the figures of walkassist sim --plot from a recorded session')
    plt.add_argument('bag', type=Path, help='bag directory or .mcap file')
    plt.add_argument('--out', type=Path, required=True, metavar='DIR', help='directory of the PNG files')
    plt.add_argument('--compare', type=Path, default=None, metavar='BAG2',
                     help='a second session drawn over the first (e.g. the replayed bag)')
    plt.add_argument('--params', type=Path, default=None, help='parameter YAML (terrain, wheel geometry)')
    plt.add_argument('--quiet', action='store_true', help='no progress on stderr')
    plt.set_defaults(func=cmd_plot)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``walkassist``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format='%(levelname)s %(name)s: %(message)s')
    if getattr(args, 'force_noise', 0.0) and not 0.0 <= args.force_noise < 1.0:
        parser.error(f'--force-noise must be a fraction in [0, 1), got {args.force_noise}')
    try:
        return int(args.func(args))
    except ControlError as err:
        print(f'walkassist: error: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    raise SystemExit(main())

