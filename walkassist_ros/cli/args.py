"""Argument types and checks of the ``walkassist`` command: one-line errors, numbers in range, poses, paths."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from walkassist_ros.session.fleet_domains import parse_domains

#: The figure files of --plot and plot --out.
FIGURES = ('path.png', 'states.png', 'torques.png')

__all__ = ['COUNTS', 'DURATION', 'FIGURES', 'PACE', 'POSITION_LIMIT', 'REPEAT', 'SEED', 'THETA_LIMIT', 'TIMEOUT',
           'TOLERANCE', 'CliError', 'Parser', 'UsageError', 'check_parent', 'figure_dir', 'force_noise_type',
           'new_file', 'number_type', 'pose_type', 'topic_type']


#: Largest |x|, |y| [m] of --start and --goal (as the planner's goal.x, goal.y), and of |theta| [rad].
POSITION_LIMIT = 1e4
THETA_LIMIT = 2.0 * math.pi


class CliError(Exception):
    """A bad input: one line on stderr, exit code 2."""


class UsageError(CliError):
    """A bad command line, as argparse words it (``prog: error: ...``)."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (no usage block), exit code 2."""

    def error(self, message: str) -> NoReturn:
        """Raise UsageError with ``prog: error: message``."""
        raise UsageError(f'{self.prog}: error: {message}')


def number_type(what: str, low: float, high: float, *, low_open: bool = False, integer: bool = False,
                unit: str = '') -> Callable[[str], Any]:
    """An argparse type: a finite number (an integer if asked) in [low, high] (``low_open``: (low, high])."""
    ends = (f'{low}', f'{high}') if integer else (f'{low:g}', f'{high:g}')
    interval = f'{"(" if low_open else "["}{ends[0]}, {ends[1]}]' + (f' {unit}' if unit else '')

    def parse(text: str) -> float | int:
        try:
            value: float | int = int(text, 10) if integer else float(text)
        except ValueError:
            kind = 'an integer' if integer else 'a number'
            msg = f'{what} must be {kind} in {interval}, got {text!r}'
            raise argparse.ArgumentTypeError(msg) from None
        ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
        if not ok:
            msg = f'{what} must be {"an integer" if integer else "a finite number"} in {interval}, got {text!r}'
            raise argparse.ArgumentTypeError(msg)
        return value
    parse.__name__ = what
    return parse


TIMEOUT = number_type('a wall-clock time', 0.0, 86400.0, low_open=True, unit='s')


DURATION = number_type('a duration', 0.0, 1e6, low_open=True, unit='s')


PACE = number_type('a pace factor', 0.0, 1000.0, low_open=True)


TOLERANCE = number_type('a tolerance', 0.0, 1e6)


REPEAT = number_type('a count of runs', 1, 1000, integer=True)


SEED = number_type('a seed', 0, 2**32 - 1, integer=True)


COUNTS = number_type('encoder counts per revolution', 0, 10**7, integer=True)


WORKERS = number_type('a count of worker processes', 1, 1024, integer=True)


def domains_type(text: str) -> tuple[int, ...]:
    """An argparse type: ``FIRST-LAST`` (or one id), ROS_DOMAIN_IDs in [0, 101]."""
    try:
        return parse_domains(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def cluster_type(text: str) -> str:
    """An argparse type: a Dask scheduler address, ``tcp://host:port`` (or ``tls://``, ``inproc://``)."""
    scheme, sep, rest = text.partition('://')
    if not sep or scheme not in ('tcp', 'tls', 'inproc', 'ucx', 'ws', 'wss') or not rest:
        msg = f'a Dask scheduler address is SCHEME://HOST:PORT, e.g. tcp://10.0.0.5:8786, got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return text


def force_noise_type(text: str) -> float:
    """An argparse type: the force sensor's noise, a fraction of F in [0, 1)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        msg = f'the force noise must be a fraction in [0, 1), got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return value


def pose_type(text: str) -> tuple[float, float, float]:
    """An argparse type: ``X,Y,THETA`` [m, m, rad], finite, |X|, |Y| <= 10 km, |THETA| <= 2 pi."""
    parts = text.split(',')
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        msg = f'a pose must be X,Y,THETA (three numbers: m, m, rad), got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    x, y, theta = values
    if abs(x) > POSITION_LIMIT or abs(y) > POSITION_LIMIT or abs(theta) > THETA_LIMIT:
        msg = (f'a pose must have |X|, |Y| <= {POSITION_LIMIT:g} m and |THETA| <= 2 pi rad, got {text!r}')
        raise argparse.ArgumentTypeError(msg)
    return x, y, theta


def topic_type(text: str) -> str:
    """An argparse type: a valid ROS 2 topic name."""
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_topic_name import validate_topic_name

    try:
        validate_topic_name(text)
    except InvalidTopicNameException as err:
        reason = str(err).splitlines()[0].removeprefix('Invalid topic name: ').rstrip(':')
        msg = f'invalid topic name {text!r}: {reason}'
        raise argparse.ArgumentTypeError(msg) from None
    return text


def new_file(path: Path, overwrite: bool, option: str) -> None:
    """Refuse to replace an existing file (without --overwrite) or a directory."""
    if path.is_dir():
        raise CliError(f'{option} {path}: is a directory; {option} names a file')
    if path.exists() and not overwrite:
        raise CliError(f'{option} {path}: exists; pass --overwrite to replace it')
    check_parent(path, option)


def figure_dir(path: Path, overwrite: bool, option: str) -> None:
    """Refuse a figure directory that is a file, or holds figures already (without --overwrite)."""
    if path.exists() and not path.is_dir():
        raise CliError(f'{option} {path}: is a file; {option} names a directory for {", ".join(FIGURES)}')
    existing = [f for f in FIGURES if (path / f).exists()]
    if existing and not overwrite:
        raise CliError(f'{option} {path}: holds {", ".join(existing)} already; pass --overwrite to replace them')
    check_parent(path / FIGURES[0], option)


def check_parent(path: Path, option: str) -> None:
    """The nearest existing ancestor of ``path`` must be a directory."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise CliError(f'{option} {path}: {parent} is not a directory')
            return
