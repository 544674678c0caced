"""Sizes: no source file over about 500 lines unless it is one thing, no function over about 80 lines.

A file or function over its limit must be named below with the reason; an entry that is no
longer over its limit must be removed (the lists only shrink). PENDING holds what the redesign
has not split yet.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILE_LINES = 520
FUNCTION_LINES = 85

#: Files over FILE_LINES that are one thing, and why.
ONE_THING = {
    'walkassist_ros/control/terrain.py': 'the terrain models z(y) and the predictive slope, eqs. (30)-(31)',
    'walkassist_ros/control/odometry.py': 'one estimator, eqs. O1-O12',
    'walkassist_ros/control/guidance.py': 'the MPC step of Section VI',
    'walkassist_ros/control/params.py': 'the parameter dataclasses and their bounds',
    'walkassist_ros/can/protocol.py': 'the DBC codec',
}

#: Not split yet (issue 11): files over FILE_LINES and functions over FUNCTION_LINES.
PENDING: set[str] = set()


def _over() -> set[str]:
    out = set()
    for path in sorted((ROOT / 'walkassist_ros').rglob('*.py')):
        rel = path.relative_to(ROOT).as_posix()
        text = path.read_text(encoding='utf-8')
        if text.count('\n') > FILE_LINES:
            out.add(rel)
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                assert node.end_lineno is not None
                if node.end_lineno - node.lineno + 1 > FUNCTION_LINES:
                    out.add(f'{rel}:{node.name}')
    return out


def test_no_file_or_function_grows_past_its_limit() -> None:
    """Every file over FILE_LINES lines and function over FUNCTION_LINES is one thing or pending."""
    unexpected = sorted(_over() - set(ONE_THING) - PENDING)
    assert not unexpected, f'over the size limits: {unexpected}'


def test_the_lists_only_shrink() -> None:
    """An entry that is within its limit now is removed from the lists."""
    stale = sorted((set(ONE_THING) | PENDING) - _over())
    assert not stale, f'within the limits now, remove from test_sizes.py: {stale}'
