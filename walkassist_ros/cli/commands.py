"""The ``walkassist`` command: simulate a guided walk, run the node graph, benchmark, record and replay bags.

Every command runs inside one error boundary (:func:`main`): a bad input (an option,
a parameter file, a bag, an output path) is one line on stderr naming the input and
what is expected, exit code 2; an unexpected error is one line and the hint
``--verbose for the traceback``, exit code 1. A command whose goal is not met (the
walk did not reach its goal, the bag check found damage) exits 1.
"""

from __future__ import annotations

import argparse
import logging
import sys
import traceback
from collections.abc import Sequence
from typing import Any

from walkassist_ros.cli import bag, bench, calibrate, replay, session, sim, walk
from walkassist_ros.cli.args import CliError, Parser, UsageError
from walkassist_ros.cli.bag import name_bag
from walkassist_ros.control.errors import ControlError

__all__ = ['build_parser', 'main']

log = logging.getLogger('walkassist')


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``walkassist``: the common options, then each command family's sub-commands."""
    common = Parser(add_help=False)
    common.add_argument('-v', '--verbose', action='store_true', default=argparse.SUPPRESS,
                        help='log debug messages; print the traceback of an unexpected error')
    parser = Parser(prog='walkassist', description=__doc__.split('\n')[0], parents=[common])
    parser.set_defaults(verbose=False)
    sub = parser.add_subparsers(dest='command', required=True)

    def add(name: str, **kwargs: Any) -> argparse.ArgumentParser:
        return sub.add_parser(name, parents=[common], **kwargs)

    sim.add_parsers(add)
    walk.add_parsers(add)
    calibrate.add_parser(add)
    bench.add_parsers(add)
    bag.add_parsers(add, common)
    replay.add_parsers(add)
    session.add_parsers(add)
    return parser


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
        text = name_bag(str(err), bag) if isinstance(err, ReaderError) else str(err)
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
