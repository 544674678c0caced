"""The ``walkassist`` command: simulate a guided walk, run the node graph, benchmark, record and replay bags.

Every command runs inside one error boundary (:func:`main`): a bad input (an option,
a parameter file, a bag, an output path) is one line on stderr naming the input and
what is expected, exit code 2; an unexpected error is one line and the hint
``--verbose for the traceback``, exit code 1. A command whose goal is not met (the
walk did not reach its goal, the bag check found damage) exits 1.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from walkassist_ros.cli.args import (
    COUNTS,
    DURATION,
    PACE,
    REPEAT,
    SEED,
    TIMEOUT,
    TOLERANCE,
    WORKERS,
    CliError,
    Parser,
    UsageError,
    check_parent,
    cluster_type,
    domains_type,
    figure_dir,
    force_noise_type,
    new_file,
    number_type,
    pose_type,
    topic_type,
)
from walkassist_ros.control.errors import ControlError
from walkassist_ros.control.params import Config, Mode
from walkassist_ros.sim.walk import (
    LOG_COLUMNS,
    PAPER,
    POSE_SOURCES,
    SCENARIOS,
    Scenario,
    SimOptions,
    SimResult,
    at_goal,
    run_walk,
)

__all__ = ['main']

log = logging.getLogger('walkassist')


_CLOCK_RATE = number_type('a /clock rate', 0.0, 10000.0, low_open=True, unit='Hz')
_ACCEL_NOISE = number_type('an accelerometer noise', 0.0, 100.0, unit='m/s^2')


def _params(path: Path | None) -> Config:
    """The library Config from a ROS 2 parameter file (ROS's parser and rules; default config/walkassist.yaml)."""
    from walkassist_ros.session.paramfiles import load_config

    return load_config(path)


def _config(args: argparse.Namespace) -> Config:
    config = _params(args.params)
    if getattr(args, 'mode', None):
        config = config.replace(mode=Mode(args.mode))
    return config


def _plant(args: argparse.Namespace, config: Config) -> Any:
    """The simulated walker of ``--plant-params`` (None: the controller's model)."""
    if getattr(args, 'plant_params', None) is None:
        return None
    from walkassist_ros.session.paramfiles import load_plant

    return load_plant(args.plant_params, config)


def _plant_summary(plant: Any, config: Config) -> dict[str, Any]:
    """The plant where it differs from the model, for --json: robot fields (plant, model), terrain, user."""
    u = plant.user
    return {'robot': {k: {'plant': a, 'model': b} for k, a, b in
                      ((k, *v) for k, v in plant.differs(config.robot).items())},
            'terrain': dict(plant.terrain_config) if plant.terrain_config is not None else 'model',
            'user': {'mean': u.mean, 'ripple': u.ripple, 'period': u.period,
                     'release_after': u.release_after if math.isfinite(u.release_after) else None}}


def _plant_line(plant: Any, config: Config) -> str:
    """One line: how the simulated walker differs from the controller's model."""
    diffs = ', '.join(f'{k} {a:g} (model {b:g})' for k, (a, b) in plant.differs(config.robot).items())
    terrain = 'its own terrain' if plant.terrain_config is not None else "the model's terrain"
    return f'plant: {diffs or "the model robot"}; {terrain}; user push {plant.user.mean:g} N'


def _scenario(args: argparse.Namespace) -> Scenario:
    """The named scenario with the route of the parameter file's planner section, then --start and --goal."""
    from walkassist_ros.control.path import Pose2D
    from walkassist_ros.session.paramfiles import route_from_file

    base = SCENARIOS[args.scenario]
    start, goal = route_from_file(args.params)
    start = args.start or start
    goal = args.goal or goal
    if start is None and goal is None:
        return base
    s = Pose2D(*start) if start is not None else base.start
    g = Pose2D(*goal) if goal is not None else base.goal
    return Scenario('route', s, g)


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
        *((('believed error x (odometry)', abs(result.believed_error['x']), None, ' m'),
           ('believed error y (odometry)', abs(result.believed_error['y']), None, ' m'),
           ('believed error theta (odometry)', abs(result.believed_error['theta']), None, ' rad'))
          if result.believed_error is not None else ()),
        ('min brake gain K', result.min_gain, None, ' N m s/rad'),
        ('mass estimate (load)', result.mass_log[-1][1] if result.mass_log else None, None, ' kg'),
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


def _not_reached(command: str, message: str) -> int:
    print(f'walkassist {command}: goal not reached: {message}', file=sys.stderr)
    return 1


def cmd_sim(args: argparse.Namespace) -> int:
    """Simulate a guided walk and print the result table or JSON; exit 1 when the goal is not reached."""
    if args.log is not None:
        new_file(args.log, args.overwrite, '--log')
    if args.plot is not None:
        figure_dir(args.plot, args.overwrite, '--plot')
    config = _config(args)
    scenario = _scenario(args)
    plant = _plant(args, config)
    opts = SimOptions(force_noise=args.force_noise, seed=args.seed, encoder_counts=args.encoder_counts,
                      accel_noise=args.accel_noise, **({'user': plant.user} if plant is not None else {}))
    if args.pose == 'odometry':
        from walkassist_ros.session.calibrate import odometry_sensors

        opts = dataclasses.replace(opts, pose='odometry',
                                   odometry=odometry_sensors(args.params, gyro_noise=args.gyro_noise))
    result = run_walk(scenario, config, opts, plant_robot=plant.robot if plant is not None else None,
                      plant_terrain=plant.terrain if plant is not None else None)
    if args.log:
        write_log(result, Path(args.log))
    if args.plot:
        from walkassist_ros.control.terrain import terrain_from_config
        from walkassist_ros.sim.plots import write_figures

        terrain = terrain_from_config(config.terrain, config.base_dir)
        waypoints = [(w.x, w.y, w.theta) for w in result.path.waypoints]
        files = write_figures(result.log, Path(args.plot), waypoints=waypoints,
                              height=terrain.height, path_xy=result.path.sample(0.05),
                              title=f'{result.scenario}, {result.mode} mode')
        if not args.json:
            print('figures: ' + ', '.join(str(f) for f in files))
    if args.json:
        out = result.summary()
        if plant is not None:
            out['plant'] = _plant_summary(plant, config)
        print(json.dumps(out, default=_json_default))
    else:
        if plant is not None:
            print(_plant_line(plant, config))
        print(result_table(result))
        if args.log:
            print(f'time series: {args.log}')
    return 0 if result.goal_reached else _not_reached('sim', result.message)


def _mass_factors(text: str) -> tuple[float, ...]:
    from walkassist_ros.sim.trials import mass_factors

    try:
        return mass_factors(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def cmd_trials(args: argparse.Namespace) -> int:
    """The hold-out routes with the plant's mass off the model's: a table (or JSON); exit 1 if one is not reached."""
    from walkassist_ros.sim.trials import TRIAL_ROUTES, run_trials, trials_table

    routes = args.routes.split(',') if args.routes else ['s_shape', 'turn_around', *(f'random_{k}' for k in range(5))]
    unknown = [r for r in routes if r not in TRIAL_ROUTES]
    if unknown:
        raise CliError(f'--routes: unknown route(s) {", ".join(unknown)}; choose from {", ".join(TRIAL_ROUTES)}')
    config = _config(args)
    trials = run_trials(args.mass, routes, config)
    if args.json:
        print(json.dumps([dataclasses.asdict(t) for t in trials], default=_json_default))
    else:
        print(f'walkassist trials: {config.mode.value} mode, model mass {config.robot.mass:g} kg, load estimate '
              f'{"on" if config.load.enabled else "off"}')
        print(trials_table(trials))
    return 0 if all(t.reached for t in trials) else 1


def _json_default(o: object) -> Any:
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, np.generic):
        return o.item()
    msg = f'not JSON serialisable: {type(o).__name__}'
    raise TypeError(msg)


def cmd_bench(args: argparse.Namespace) -> int:
    """Run the benchmarks (walkassist_ros/bench/) and print JSON."""
    from walkassist_ros.bench import SECTIONS, run_bench

    sections = args.only.split(',') if args.only else list(SECTIONS)
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise CliError(f'--only: unknown bench section(s) {", ".join(unknown)}; choose from {", ".join(SECTIONS)}')
    out = run_bench(_config(args), sections, args.repeat)
    print(json.dumps(out, indent=2, default=_json_default))
    return 1 if any(isinstance(v, dict) and 'error' in v for v in out.values()) else 0


def cmd_walk(args: argparse.Namespace) -> int:
    """Run the node graph (planner, mpc_controller, mock_hardware) in one process; exit 1 if the goal is not reached."""
    from walkassist_ros.session.graph import result_table as graph_table
    from walkassist_ros.session.graph import run_graph

    if args.record and Path(args.record).exists() and not args.overwrite:
        raise CliError(f'--record {args.record}: exists; pass --overwrite to replace it')
    config = _config(args)
    scenario = _scenario(args)
    if at_goal(scenario.start, scenario.goal, config.guidance.waypoint_tolerance):
        # nothing to walk: the planner would plan an empty route, which the controller waits past
        message = 'goal reached at once: the start is the goal (the node graph was not started)'
        if args.json:
            print(json.dumps({'scenario': scenario.name, 'goal_reached': True, 'duration': 0.0, 'message': message}))
        else:
            print(f'walkassist walk: {scenario.name}: {message}')
        return 0
    plant = _plant(args, config)
    overrides = []
    if plant is not None:
        from rclpy.parameter import Parameter

        from walkassist_ros.session.paramfiles import plant_values

        overrides = [Parameter(k, value=v) for k, v in plant_values(args.plant_params).items()]
    result = run_graph(scenario, config, real_time=args.real_time, executor=args.executor,
                       timeout=args.timeout, record=args.record, record_overwrite=args.overwrite,
                       hardware=args.hardware, mock_overrides=overrides)
    sim = None
    if not args.no_compare:
        sim = run_walk(scenario, config, SimOptions(user=plant.user) if plant is not None else None,
                       plant_robot=plant.robot if plant is not None else None,
                       plant_terrain=plant.terrain if plant is not None else None)
    if args.json:
        out = result.summary()
        if sim is not None:
            out['walkassist_sim'] = sim.summary()
        print(json.dumps(out, default=_json_default))
    else:
        print(graph_table(result, sim))
    return 0 if result.goal_reached else _not_reached('walk', result.message)


def cmd_bag_info(args: argparse.Namespace) -> int:
    """Print a bag's topics, types, counts, duration and rates (with --check: read and verify everything)."""
    from walkassist_ros.bag import BagError, format_info, info

    if not args.check:
        print(format_info(info(args.bag)))
        return 0
    try:
        print(format_info(info(args.bag)))
    except BagError as err:
        print(f'walkassist: error: {_name_bag(str(err), args.bag)}', file=sys.stderr)
    return cmd_bag_check(args)


def cmd_bag_check(args: argparse.Namespace) -> int:
    """Read every chunk and message of a bag; verify CRCs, sizes, indexes and metadata.yaml. Exit 1 if damaged."""
    from walkassist_ros.bag.check import check_bag

    report = check_bag(args.bag)
    print(report.format())
    return 0 if report.healthy else 1


def cmd_bag_recover(args: argparse.Namespace) -> int:
    """Repair a damaged or unfinished bag: every intact chunk into a new bag (or in place)."""
    from walkassist_ros.bag import recover

    def progress(done: int, total: int) -> None:
        if total and sys.stderr.isatty():
            print(f'\rrecovering: {done}/{total} messages', end='' if done < total else '\n', file=sys.stderr)

    if args.out is not None and args.in_place:
        raise CliError('bag recover: --out and --in-place exclude each other')
    if args.keep_original and not args.in_place:
        raise CliError('bag recover: --keep-original goes with --in-place (without it the original is kept anyway)')
    result = recover(args.bag, progress=progress, in_place=args.in_place, out=args.out,
                     overwrite=args.overwrite, keep_original=args.keep_original)
    print(result.summary())
    return 0


def cmd_bag_convert(args: argparse.Namespace) -> int:
    """Convert a sqlite3 (.db3) bag to an MCAP bag (messages byte for byte)."""
    from walkassist_ros.bag.convert import convert

    result = convert(args.bag, args.out, overwrite=args.overwrite)
    print(result.summary())
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    """Record topics to a bag until Ctrl-C (or --duration)."""
    from walkassist_ros.nodes.recorder import record

    result = record(args.output, args.topics, overwrite=args.overwrite, use_sim_time=args.use_sim_time,
                    duration=args.duration, compression='' if args.compression == 'none' else args.compression)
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


def _fleet_mode(args: argparse.Namespace) -> bool:
    """True if ``walkassist replay`` was given many bags, many parameter files or a fleet option."""
    return (len(args.bag) > 1 or len(args.params or []) > 1 or args.workers is not None
            or args.cluster is not None or args.summary is not None)


def cmd_replay(args: argparse.Namespace) -> int:
    """Replay a recorded session through the mpc_controller node; write a bag; compare the commands."""
    from walkassist_ros.session.replay import replay

    if _fleet_mode(args):
        return cmd_fleet(args)
    result = replay(args.bag[0], args.params[0] if args.params else None, args.out, overwrite=args.overwrite,
                    transport=args.transport, tolerance=args.tolerance,
                    progress=None if args.quiet else _progress('replay'), quiet=not args.verbose, order=args.order)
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


def _fleet_progress() -> Any:
    """The fleet's progress bar on stderr: redrawn in place on a TTY, else one line per finished pair."""
    from walkassist_ros.session.fleet import progress_bar

    tty = sys.stderr.isatty()

    def report(done: int, total: int, row: Any) -> None:
        bar = progress_bar(done, total)
        if tty:
            print(f'\rreplay: {bar}', end='\n' if done >= total else '', file=sys.stderr, flush=True)
        else:
            status = 'ok' if row.ok else f'FAILED {row.error}'
            print(f'replay: {bar} ({Path(row.bag).name}, {Path(row.params).name}: {status})', file=sys.stderr,
                  flush=True)
    return report


def cmd_fleet(args: argparse.Namespace) -> int:
    """Replay every (bag, parameter file) pair in parallel; print the summary; exit 1 if a pair failed."""
    from walkassist_ros.session.fleet import SUMMARY_FILES, run_fleet

    if args.workers is not None and args.cluster is not None:
        raise CliError('--workers and --cluster exclude each other (a cluster has its own workers)')
    if args.summary is not None:
        if args.summary.exists() and not args.summary.is_dir():
            raise CliError(f'--summary {args.summary}: is a file; --summary names a directory')
        existing = [f for f in SUMMARY_FILES if (args.summary / f).exists()]
        if existing and not args.overwrite:
            raise CliError(f'--summary {args.summary}: holds {", ".join(existing)} already; '
                           'pass --overwrite to replace them')
        check_parent(args.summary / SUMMARY_FILES[0], '--summary')
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise CliError(f'--out {args.out}: is a file; with many pairs --out names the directory of the replayed bags')
    result = run_fleet(args.bag, args.params or [None], out_dir=args.out, workers=args.workers,
                       cluster=args.cluster, domains=args.domains,
                       progress=None if args.quiet else _fleet_progress(), overwrite=args.overwrite,
                       transport=args.transport, tolerance=args.tolerance, order=args.order, quiet=not args.verbose)
    if args.summary is not None:
        written = result.write(args.summary)
        if not args.quiet:
            print(f'replay: summary in {", ".join(str(p) for p in written)}', file=sys.stderr)
    if args.json:
        print(json.dumps(result.to_json(), default=_json_default))
    else:
        print(result.format())
    return 1 if result.failed else 0


def cmd_play(args: argparse.Namespace) -> int:
    """Publish a bag's topics at their recorded pace (x --rate), optionally with /clock."""
    from walkassist_ros.session.play import play

    result = play(args.bag, rate=args.rate, topics=args.topics or None, clock=args.clock,
                  clock_rate=args.clock_rate, progress=None if args.quiet else _progress('play'))
    print(result.format())
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Draw the figures of walkassist sim --plot from a recorded session (and a second one over it)."""
    from walkassist_ros.session.plot import plot_bag

    figure_dir(args.out, args.overwrite, '--out')
    config = _params(args.params)
    try:
        files, main, other = plot_bag(args.bag, args.out, compare=args.compare, config=config,
                                      progress=None if args.quiet else _progress('plot'))
    except RuntimeError as err:  # matplotlib missing
        raise CliError(str(err)) from None
    print(f'figures ({main.duration:.2f} s, pose from {main.pose_source}'
          + (f'; compared with {args.compare}' if other is not None else '') + '): '
          + ', '.join(str(f) for f in files))
    return 0


def _route_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--start', type=pose_type, default=None, metavar='X,Y,THETA',
                        help="start pose [m, m, rad] (default: the scenario's, or the params file's planner start.*)")
    parser.add_argument('--goal', type=pose_type, default=None, metavar='X,Y,THETA',
                        help="goal pose [m, m, rad] (default: the scenario's, or the params file's planner goal.*)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``walkassist``."""
    common = Parser(add_help=False)
    common.add_argument('-v', '--verbose', action='store_true', default=argparse.SUPPRESS,
                        help='log debug messages; print the traceback of an unexpected error')
    parser = Parser(prog='walkassist', description=__doc__.split('\n')[0], parents=[common])
    parser.set_defaults(verbose=False)
    sub = parser.add_subparsers(dest='command', required=True)

    def add(name: str, **kwargs: Any) -> argparse.ArgumentParser:
        return sub.add_parser(name, parents=[common], **kwargs)

    params_help = "ROS 2 parameter file (default: config/walkassist.yaml); read with ROS's own parser"
    plant_help = ('mock_hardware parameter file of the simulated walker (plant.robot.*, plant.terrain.*, user.*), '
                  "apart from the controller's --params (docs/nodes.md, mock_hardware)")
    sim = add('sim', help="simulate a guided walk (the paper's Section VII)")
    sim.add_argument('--scenario', choices=sorted(SCENARIOS), default='s_shape')
    _route_options(sim)
    sim.add_argument('--mode', choices=[m.value for m in Mode], default=None,
                     help='active (brakes + gravity compensation) or passive (brakes only); default from --params')
    sim.add_argument('--params', type=Path, default=None, help=params_help)
    sim.add_argument('--plant-params', type=Path, default=None, metavar='FILE', help=plant_help)
    sim.add_argument('--force-noise', type=force_noise_type, default=0.0, metavar='FRACTION',
                     help='force sensor noise, uniform within this fraction of F, drawn each period')
    sim.add_argument('--seed', type=SEED, default=0)
    sim.add_argument('--encoder-counts', type=COUNTS, default=0,
                     help='encoder counts per wheel revolution (0: ideal)')
    sim.add_argument('--accel-noise', type=_ACCEL_NOISE, default=0.0, help='accelerometer noise, m/s^2 per axis')
    sim.add_argument('--pose', choices=POSE_SOURCES, default='ideal',
                     help="the guidance's pose: ideal (the true pose) or odometry (as the node: the plant's encoders "
                          "and a gyro, the model's r and b, odom.* of --params)")
    sim.add_argument('--gyro-noise', type=number_type('a gyro noise', 0.0, 1.0, unit='rad/s'), default=0.0,
                     help='--pose odometry: the gyro noise per reading at 200 Hz, rad/s')
    sim.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    sim.add_argument('--plot', type=Path, default=None, metavar='DIR', help='write PNG figures like Figs. 5-10')
    sim.add_argument('--log', type=Path, default=None, metavar='FILE', help='write the time series as CSV')
    sim.add_argument('--overwrite', action='store_true', help='replace an existing --log file or --plot figures')
    sim.set_defaults(func=cmd_sim)

    trials = add('trials', help="the hold-out routes with the plant's mass off the controller's model")
    trials.add_argument('--mass', type=_mass_factors, default=_mass_factors('0.6:1.6:0.1'), metavar='FACTORS',
                        help="plant mass over the model's: FIRST:LAST:STEP or a list (default 0.6:1.6:0.1)")
    trials.add_argument('--routes', default='', metavar='NAMES',
                        help='comma-separated routes of sim/trials.py (default: s_shape, turn_around, random_0..4)')
    trials.add_argument('--mode', choices=[m.value for m in Mode], default=None)
    trials.add_argument('--params', type=Path, default=None, help=params_help)
    trials.add_argument('--json', action='store_true', help='print one JSON list instead of the table')
    trials.set_defaults(func=cmd_trials)

    walk = add('walk', help='the ROS 2 node graph with the mock hardware on a scenario (one process)')
    walk.add_argument('--scenario', choices=sorted(SCENARIOS), default='s_shape')
    _route_options(walk)
    walk.add_argument('--mode', choices=[m.value for m in Mode], default=None)
    walk.add_argument('--params', type=Path, default=None, help=params_help)
    walk.add_argument('--plant-params', type=Path, default=None, metavar='FILE', help=plant_help)
    walk.add_argument('--real-time', action='store_true', help='run at wall-clock pace (default: simulated time)')
    walk.add_argument('--executor', choices=('events', 'single', 'multi'), default='events',
                      help='rclpy executor of the graph (default: %(default)s, the fastest here)')
    walk.add_argument('--timeout', type=TIMEOUT, default=600.0, help='wall-clock limit, s')
    walk.add_argument('--no-compare', action='store_true', help='do not run walkassist sim beside it')
    walk.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    walk.add_argument('--hardware', choices=('can', 'cia402', 'topics'), default='can',
                      help='can: the real CAN driver and sensor nodes against the mock on a virtual CAN bus '
                           '(default); cia402: the same with the wheel drives as CANopen CiA 402 drives; '
                           'topics: the mock stands in for the drivers at topic level (faster)')
    walk.add_argument('--record', default=None, metavar='BAG', help='record the session to this bag directory')
    walk.add_argument('--overwrite', action='store_true', help='replace an existing bag at --record')
    walk.set_defaults(func=cmd_walk)

    from walkassist_ros.cli.calibrate import add_parser as add_calibrate

    add_calibrate(add)

    bench = add('bench', help='benchmark the guidance step and closed-loop runs (JSON)')
    bench.add_argument('--params', type=Path, default=None, help=params_help)
    bench.add_argument('--repeat', type=REPEAT, default=3, help='closed-loop runs per scenario')
    bench.add_argument('--only', default='', metavar='SECTIONS',
                       help='comma-separated: guidance, latency, graph, can, can_latency, graph_can, bag, recorder, '
                            'replay, fleet (default: all)')
    bench.set_defaults(func=cmd_bench, mode=None)

    bag = add('bag', help='inspect, check, repair and convert rosbag2 bags')
    bag_sub = bag.add_subparsers(dest='bag_command', required=True)

    def add_bag(name: str, **kwargs: Any) -> argparse.ArgumentParser:
        return bag_sub.add_parser(name, parents=[common], **kwargs)

    bag_info = add_bag('info', help='topics, types, counts, duration and rates of a bag')
    bag_info.add_argument('bag', type=Path, help='bag directory, .mcap or .db3 file')
    bag_info.add_argument('--check', action='store_true',
                          help='also read every chunk and message and verify them (as bag check); exit 1 if damaged')
    bag_info.set_defaults(func=cmd_bag_info)
    bag_check = add_bag('check', help='read every chunk and message; verify CRCs, sizes and indexes; exit 1 if damaged')
    bag_check.add_argument('bag', type=Path, help='bag directory or .mcap file')
    bag_check.set_defaults(func=cmd_bag_check)
    bag_recover = add_bag('recover', help='repair a damaged or unfinished bag (keeps every intact chunk)')
    bag_recover.add_argument('bag', type=Path, help='bag directory or .mcap file')
    bag_recover.add_argument('--out', type=Path, default=None, metavar='DIR',
                             help='the repaired bag (default: BAG_recovered beside BAG)')
    bag_recover.add_argument('--overwrite', action='store_true', help='replace an existing --out bag')
    bag_recover.add_argument('--in-place', action='store_true', help="put the repaired file in the original's place")
    bag_recover.add_argument('--keep-original', action='store_true',
                             help='with --in-place: keep the old file as *.mcap.orig')
    bag_recover.set_defaults(func=cmd_bag_recover)
    bag_convert = add_bag('convert', help='convert a sqlite3 (.db3, Humble-era) bag to MCAP')
    bag_convert.add_argument('bag', type=Path, help='bag directory or .db3 file')
    bag_convert.add_argument('--out', type=Path, default=None, metavar='DIR', help='MCAP bag (default: BAG_mcap)')
    bag_convert.add_argument('--overwrite', action='store_true', help='replace an existing --out bag')
    bag_convert.set_defaults(func=cmd_bag_convert)

    rec = add('record', help='record topics to a rosbag2-compatible MCAP bag until Ctrl-C')
    rec.add_argument('-o', '--output', type=Path, default=None,
                     help='bag directory (default: walkassist_<date>-<time>)')
    rec.add_argument('topics', nargs='*', type=topic_type,
                     help='topics (default: every walker topic, /diagnostics and /clock)')
    rec.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    rec.add_argument('--use-sim-time', action='store_true', help='stamp messages with /clock time')
    rec.add_argument('--duration', type=DURATION, default=None, metavar='S', help='stop after S seconds')
    rec.add_argument('--compression', choices=('zstd', 'lz4', 'none'), default='zstd', help='chunk compression')
    rec.set_defaults(func=cmd_record)

    rep = add('replay', help='replay recorded sessions through the mpc_controller node; compare (many bags and '
              'parameter files: every pair, in parallel)')
    rep.add_argument('bag', type=Path, nargs='+', help='bag directory, .mcap or .db3 file (recorded inputs: '
                     'wheel_states, user_force, imu, waypoints); several: a fleet replay')
    rep.add_argument('--params', type=Path, action='append', default=None, metavar='YAML',
                     help='controller parameters (ROS 2 parameter file; overrides what the bag recorded); '
                     'repeat it for a fleet replay of every bag with every file')
    rep.add_argument('--out', type=Path, default=None, metavar='BAG',
                     help='output bag (default: BAG_replay); fleet replay: the directory to keep the replayed '
                     'bags in (default: not kept)')
    rep.add_argument('--workers', type=WORKERS, default=None, metavar='N',
                     help='fleet replay on a process pool of N workers (default: the CPU count)')
    rep.add_argument('--cluster', type=cluster_type, default=None, metavar='ADDRESS',
                     help='fleet replay on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786)')
    rep.add_argument('--summary', type=Path, default=None, metavar='DIR',
                     help='fleet replay: write summary.csv, summary.json and distribution.png into DIR')
    rep.add_argument('--domains', type=domains_type, default=None, metavar='FIRST-LAST',
                     help='fleet replay: the ROS_DOMAIN_IDs the workers claim, one per running pair and machine '
                     '(default: $WALKASSIST_FLEET_DOMAINS, else 1-101)')
    rep.add_argument('--overwrite', action='store_true', help='replace an existing output bag')
    rep.add_argument('--transport', choices=('direct', 'topics'), default='direct',
                     help='hand the inputs to the subscriptions directly (fastest) or over DDS (lock-step)')
    rep.add_argument('--order', choices=('auto', 'contract', 'recorded'), default='auto',
                     help="inputs of one instant (equal log times) in the contract's order (as the topic-level "
                     'mock publishes them) or as recorded (independent publishers: the CAN nodes, the robot); '
                     'auto: contract for a session of the topic-level mock, else recorded')
    rep.add_argument('--tolerance', type=TOLERANCE, default=1e-6, help='difference still counted as equal')
    rep.add_argument('--quiet', action='store_true', help='no progress on stderr')
    rep.add_argument('--json', action='store_true', help='print one JSON object instead of the table')
    rep.set_defaults(func=cmd_replay)

    ply = add('play', help="publish a bag's topics at their recorded pace (live replay)")
    ply.add_argument('bag', type=Path, help='bag directory, .mcap or .db3 file')
    ply.add_argument('--rate', type=PACE, default=1.0, metavar='FACTOR', help='pace factor (2: twice as fast)')
    ply.add_argument('--topics', nargs='+', default=None, metavar='TOPIC', help='only these topics (bag names)')
    ply.add_argument('--clock', action='store_true', help='publish /clock with the bag time (for use_sim_time)')
    ply.add_argument('--clock-rate', type=_CLOCK_RATE, default=100.0, metavar='HZ', help='/clock rate in bag time')
    ply.add_argument('--quiet', action='store_true', help='no progress on stderr')
    ply.set_defaults(func=cmd_play)

    plt = add('plot', help='the figures of walkassist sim --plot from a recorded session')
    plt.add_argument('bag', type=Path, help='bag directory, .mcap or .db3 file')
    plt.add_argument('--out', type=Path, required=True, metavar='DIR', help='directory of the PNG files')
    plt.add_argument('--overwrite', action='store_true', help='replace figures already in --out')
    plt.add_argument('--compare', type=Path, default=None, metavar='BAG2',
                     help='a second session drawn over the first (e.g. the replayed bag)')
    plt.add_argument('--params', type=Path, default=None, help=params_help + ' (terrain, wheel geometry)')
    plt.add_argument('--quiet', action='store_true', help='no progress on stderr')
    plt.set_defaults(func=cmd_plot)
    return parser


def _name_bag(text: str, bag: object) -> str:
    """``text``, prefixed with the bag's path unless it names a path of the bag already."""
    if bag is None or str(bag) in text:
        return text
    return f'{bag}: {text}'


def _one_line(text: str) -> str:
    return ' '.join(text.split())


def _oserror(err: OSError) -> str:
    where = err.filename if err.filename is not None else ''
    what = err.strerror or str(err)
    return f'{where}: {what}' if where else what


def _internal(err: BaseException, verbose: bool) -> int:
    """An unexpected error: the traceback if ``verbose``, one line, exit code 1."""
    if verbose:
        traceback.print_exc()
    print(f'walkassist: internal error: {type(err).__name__}: {_one_line(str(err))}'
          + ('' if verbose else ' (--verbose for the traceback)'), file=sys.stderr)
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``walkassist``: the error boundary of every command (see the module docstring)."""
    from walkassist_ros.bag.errors import BagError, ReaderError

    argv = list(sys.argv[1:] if argv is None else argv)
    verbose = any(a in ('-v', '--verbose') for a in argv)
    args = None
    try:
        args = build_parser().parse_args(argv)
        verbose = bool(args.verbose)
        logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                            format='%(levelname)s %(name)s: %(message)s')
        return int(args.func(args))
    except UsageError as err:
        print(_one_line(str(err)), file=sys.stderr)
        return 2
    except CliError as err:
        text = str(err)
    except BagError as err:  # a bag that cannot be read is named; an output that cannot be written names itself
        bag = getattr(args, 'bag', None)
        if isinstance(bag, list):  # replay's bags: one names itself, several are named by their error
            bag = bag[0] if len(bag) == 1 else None
        text = _name_bag(str(err), bag) if isinstance(err, ReaderError) else str(err)
    except ControlError as err:
        text = str(err)
    except OSError as err:  # a file the command was given: named; any other OSError is unexpected
        if err.filename is None:
            return _internal(err, verbose)
        text = _oserror(err)
    except KeyboardInterrupt:
        return 130
    except SystemExit as err:  # --help, --version
        return int(err.code or 0) if not isinstance(err.code, str) else 2
    except Exception as err:  # noqa: BLE001 - the boundary: one line, the traceback on request
        return _internal(err, verbose)
    if verbose:
        traceback.print_exc()
    print(f'walkassist: error: {_one_line(text)}', file=sys.stderr)
    return 2


if __name__ == '__main__':
    raise SystemExit(main())
