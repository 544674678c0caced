"""``walkassist play`` and ``walkassist plot``: a recorded session published at its pace, or drawn."""

from __future__ import annotations

import argparse
from pathlib import Path

from walkassist_ros.cli.args import PACE, CliError, figure_dir, number_type
from walkassist_ros.cli.inputs import PARAMS_HELP, Adder, load_params
from walkassist_ros.cli.output import progress_reporter

__all__ = ['add_parsers', 'cmd_play', 'cmd_plot']

_CLOCK_RATE = number_type('a /clock rate', 0.0, 10000.0, low_open=True, unit='Hz')


def cmd_play(args: argparse.Namespace) -> int:
    """Publish a bag's topics at their recorded pace (x --rate), optionally with /clock."""
    from walkassist_ros.session.play import play

    result = play(args.bag, rate=args.rate, topics=args.topics or None, clock=args.clock,
                  clock_rate=args.clock_rate, progress=None if args.quiet else progress_reporter('play'))
    print(result.format())
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """Draw the figures of walkassist sim --plot from a recorded session (and a second one over it)."""
    from walkassist_ros.session.plot import plot_bag

    figure_dir(args.out, args.overwrite, '--out')
    config = load_params(args.params)
    try:
        files, main, other = plot_bag(args.bag, args.out, compare=args.compare, config=config,
                                      progress=None if args.quiet else progress_reporter('plot'))
    except RuntimeError as err:  # matplotlib missing
        raise CliError(str(err)) from None
    print(f'figures ({main.duration:.2f} s, pose from {main.pose_source}'
          + (f'; compared with {args.compare}' if other is not None else '') + '): '
          + ', '.join(str(f) for f in files))
    return 0


def add_parsers(add: Adder) -> None:
    """Add ``play`` and ``plot`` through the CLI's ``add(name, **kwargs)``."""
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
    plt.add_argument('--params', type=Path, default=None, help=PARAMS_HELP + ' (terrain, wheel geometry)')
    plt.add_argument('--quiet', action='store_true', help='no progress on stderr')
    plt.set_defaults(func=cmd_plot)
