"""The docs name only what exists: every test that docs/safety.md cites is a test of the suite."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_CITED = re.compile(r'`(test/[\w/]+\.py)::(test_\w+)`')


def _tests_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding='utf-8'))
    return {node.name for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name.startswith('test_')}


def test_safety_doc_names_only_existing_tests() -> None:
    """Every `test/...py::test_name` in docs/safety.md is a test function in that file."""
    text = (ROOT / 'docs' / 'safety.md').read_text(encoding='utf-8')
    cited = _CITED.findall(text)
    assert len(cited) >= 10, 'docs/safety.md cites too few tests'
    missing = [f'{f}::{t}' for f, t in cited if not (ROOT / f).is_file() or t not in _tests_of(ROOT / f)]
    assert not missing, missing


def test_nodes_doc_lists_every_controller_and_governor_parameter() -> None:
    """docs/nodes.md names every parameter of mpc_controller and of the safety governor."""
    from walkassist_ros.nodes.governor import GOVERNOR_SPECS
    from walkassist_ros.nodes.mpc_controller import NODE_SPECS

    text = (ROOT / 'docs' / 'nodes.md').read_text(encoding='utf-8')
    missing = [s.name for s in (*NODE_SPECS, *GOVERNOR_SPECS) if f'`{s.name}`' not in text]
    assert not missing, missing


def test_nodes_doc_lists_every_progress_monitor_parameter() -> None:
    """docs/nodes.md names every progress.* parameter of the library Config (the monitor's criteria)."""
    from walkassist_ros.nodes.params import config_param_specs

    text = (ROOT / 'docs' / 'nodes.md').read_text(encoding='utf-8')
    names = [s.name for s in config_param_specs() if s.name.startswith('progress.')]
    assert len(names) >= 10
    missing = [name for name in names if f'`{name}`' not in text]
    assert not missing, missing


def test_nodes_doc_lists_every_drives_parameter() -> None:
    """docs/nodes.md names every drives.* parameter of wheel_drives (the CiA 402 backend)."""
    from walkassist_ros.nodes.cia402_drive import drives_param_specs

    text = (ROOT / 'docs' / 'nodes.md').read_text(encoding='utf-8')
    missing = [s.name for s in drives_param_specs() if f'`{s.name}`' not in text]
    assert not missing, missing
