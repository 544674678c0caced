"""What the commands share of their output: JSON of numpy values, progress on stderr, a goal not reached."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

__all__ = ['json_default', 'not_reached', 'progress_reporter']


def json_default(o: object) -> Any:
    """``json.dumps``'s ``default``: numpy scalars as Python values; anything else is a TypeError."""
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, np.generic):
        return o.item()
    msg = f'not JSON serialisable: {type(o).__name__}'
    raise TypeError(msg)


def progress_reporter(what: str) -> Any:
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


def not_reached(command: str, message: str) -> int:
    """Say on stderr that ``command`` did not reach its goal; exit code 1."""
    print(f'walkassist {command}: goal not reached: {message}', file=sys.stderr)
    return 1
