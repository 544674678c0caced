"""``walkassist replay``: one recorded session through the controller, or many (bag, parameters) pairs."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from walkassist_ros.cli.args import TOLERANCE, WORKERS, CliError, check_parent, cluster_type, domains_type
from walkassist_ros.cli.inputs import Adder
from walkassist_ros.cli.output import json_default, progress_reporter
from walkassist_ros.session.fleet import SUMMARY_FILES, progress_bar, run_fleet

__all__ = ['add_parsers', 'cmd_fleet', 'cmd_replay']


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
                    progress=None if args.quiet else progress_reporter('replay'), quiet=not args.verbose,
                    order=args.order)
    if args.json:
        out = {'bag': str(result.bag), 'out': str(result.out), 'transport': result.transport, 'order': result.order,
               'inputs': result.inputs, 'outputs': result.outputs, 'session_s': result.sim_duration,
               'wall_s': result.wall_time, 'real_time_factor': result.real_time_factor,
               'identical': result.identical, 'parameters': result.parameter_sources,
               'comparison': [vars(c) for c in result.comparisons]}
        print(json.dumps(out, default=json_default))
    else:
        print(result.format())
    return 0


def _fleet_progress() -> Any:
    """The fleet's progress bar on stderr: redrawn in place on a TTY, else one line per finished pair."""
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
        print(json.dumps(result.to_json(), default=json_default))
    else:
        print(result.format())
    return 1 if result.failed else 0


def add_parsers(add: Adder) -> None:
    """Add ``replay`` through the CLI's ``add(name, **kwargs)``."""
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
