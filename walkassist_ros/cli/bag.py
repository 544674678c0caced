"""``walkassist bag info|check|recover|convert`` and ``walkassist record``: bags inspected, repaired, written."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from walkassist_ros.cli.args import DURATION, CliError, topic_type
from walkassist_ros.cli.inputs import Adder

__all__ = ['add_parsers', 'cmd_bag_check', 'cmd_bag_convert', 'cmd_bag_info', 'cmd_bag_recover', 'cmd_record',
           'name_bag']


def name_bag(text: str, bag: object) -> str:
    """``text``, prefixed with the bag's path unless it names a path of the bag already."""
    if bag is None or str(bag) in text:
        return text
    return f'{bag}: {text}'


def cmd_bag_info(args: argparse.Namespace) -> int:
    """Print a bag's topics, types, counts, duration and rates (with --check: read and verify everything)."""
    from walkassist_ros.bag import BagError, format_info, info

    if not args.check:
        print(format_info(info(args.bag)))
        return 0
    try:
        print(format_info(info(args.bag)))
    except BagError as err:
        print(f'walkassist: error: {name_bag(str(err), args.bag)}', file=sys.stderr)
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


def add_parsers(add: Adder, common: argparse.ArgumentParser) -> None:
    """Add ``bag`` (its sub-commands with the ``common`` options) and ``record`` through ``add``."""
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
