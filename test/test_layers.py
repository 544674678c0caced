"""The package's layers: every import (module-level or inside a function) goes down the stack, never up.

control/ (the method) <- rosparams, sim/, can/ <- bag/ (storage) <- nodes/ <- session/ (graphs,
record, replay, play, series, plot) <- bench/ <- cli. A module may import its own layer or the
ones below; the modules' import graph has no cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / 'walkassist_ros'

#: Layer of each top-level part of the package (lower: more basic).
LAYERS = {
    '': 0, 'control': 0, 'stats': 0, 'runtime': 0,
    'rosparams': 1, 'sim': 1, 'can': 1,
    'bag': 2,
    'nodes': 3,
    'session': 4,
    'bench': 5,
    'cli': 6, '__main__': 6,
}


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def _imports(path: Path) -> set[str]:
    """Every walkassist_ros module that ``path`` imports, anywhere in the file."""
    mod = _module(path)
    package = mod if path.name == '__init__.py' else mod.rpartition('.')[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split('.')[0] == 'walkassist_ros')
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')[:len(package.split('.')) - node.level + 1]
                name = '.'.join([*base, node.module] if node.module else base)
            else:
                name = node.module or ''
            if name.split('.')[0] == 'walkassist_ros':
                found.add(name)
                # `from pkg import module` imports pkg.module
                found.update(f'{name}.{a.name}' for a in node.names
                             if (ROOT.parent / Path(*name.split('.')) / f'{a.name}.py').is_file()
                             or (ROOT.parent / Path(*name.split('.')) / a.name / '__init__.py').is_file())
    return found


def _part(module: str) -> str:
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else ''


def _graph() -> dict[str, set[str]]:
    return {_module(p): _imports(p) for p in sorted(ROOT.rglob('*.py'))}


def test_every_part_has_a_layer() -> None:
    """Each top-level module and subpackage is placed in LAYERS."""
    parts = {_part(m) for m in _graph()}
    assert parts <= set(LAYERS), sorted(parts - set(LAYERS))


def test_no_import_goes_up_the_stack() -> None:
    """No module imports one of a higher layer (function-local imports included)."""
    up = [f'{m} ({_part(m) or "walkassist_ros"}, layer {LAYERS[_part(m)]}) imports {o} (layer {LAYERS[_part(o)]})'
          for m, targets in _graph().items() for o in sorted(targets)
          if _part(o) in LAYERS and LAYERS[_part(o)] > LAYERS[_part(m)]]
    assert not up, '\n'.join(up)


def test_the_module_graph_has_no_cycle() -> None:
    """No two modules import each other, directly or through others (a package's __init__ aside)."""
    graph = _graph()
    known = set(graph)
    # an __init__ that re-exports its package's modules is not an edge back into them
    edges = {m: {o for o in targets if o in known and not m.startswith(o + '.') and o != m}
             for m, targets in graph.items()}
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for o in sorted(edges[m]):
            if _is_init_of(o, m):
                continue
            if state.get(o) == 1:
                cycles.append([*stack[stack.index(o):], o])
            elif o not in state:
                visit(o)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m)
    assert not cycles, '\n'.join(' -> '.join(c) for c in cycles)


def _is_init_of(package: str, module: str) -> bool:
    """Whether ``package`` is a package (its __init__) that ``module`` belongs to."""
    return module.startswith(package + '.') and (ROOT.parent / Path(*package.split('.')) / '__init__.py').is_file()


@pytest.mark.parametrize('bad', ['bag', 'control'])
def test_the_checker_finds_an_upward_import(tmp_path: Path, bad: str) -> None:
    """A planted import of nodes/ in a lower layer is found (the checker can fail)."""
    planted = ROOT / bad / '_planted_for_test.py'
    planted.write_text('from walkassist_ros.nodes import params\n', encoding='utf-8')
    try:
        with pytest.raises(AssertionError, match='_planted_for_test'):
            test_no_import_goes_up_the_stack()
    finally:
        planted.unlink()


#: Third-party packages whose import is slow or that a part of the package may not need; a function-local
#: import of one of the package's own modules is there to keep one of these out of the importer's start-up.
HEAVY = frozenset({'rclpy', 'scipy', 'matplotlib', 'distributed', 'dask', 'canopen', 'cantools', 'can', 'mcap',
                   'rosbags', 'yaml'})


def _top_and_local(path: Path) -> tuple[set[str], list[tuple[str, ast.ImportFrom | ast.Import]]]:
    """Modules ``path`` imports at module level (TYPE_CHECKING blocks aside) and its function-local imports."""
    top: set[str] = set()
    local: list[tuple[str, ast.ImportFrom | ast.Import]] = []

    def visit(body: list[ast.stmt]) -> None:
        for st in body:
            if isinstance(st, (ast.FunctionDef, ast.AsyncFunctionDef)):
                local.extend((st.name, n) for n in ast.walk(st) if isinstance(n, (ast.Import, ast.ImportFrom)))
            elif isinstance(st, ast.ClassDef):
                visit(st.body)
            elif isinstance(st, ast.If) and 'TYPE_CHECKING' in ast.unparse(st.test):
                continue
            elif isinstance(st, (ast.Import, ast.ImportFrom)):
                top.update(_names(path, st))
            elif isinstance(st, (ast.If, ast.Try, ast.With)):
                for part in ('body', 'orelse', 'finalbody'):
                    visit(getattr(st, part, []))
                for handler in getattr(st, 'handlers', []):
                    visit(handler.body)

    visit(ast.parse(path.read_text(encoding='utf-8')).body)
    return top, local


def _names(path: Path, node: ast.Import | ast.ImportFrom) -> set[str]:
    """The modules one import statement of ``path`` imports (third-party ones too)."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names}
    mod = _module(path)
    package = mod if path.name == '__init__.py' else mod.rpartition('.')[0]
    if node.level:
        base = package.split('.')[:len(package.split('.')) - node.level + 1]
        name = '.'.join([*base, node.module] if node.module else base)
    else:
        name = node.module or ''
    out = {name}
    for a in node.names:
        sub = ROOT.parent / Path(*name.split('.'), a.name)
        if sub.with_suffix('.py').is_file() or (sub / '__init__.py').is_file():
            out.add(f'{name}.{a.name}')
    return out


def _heavy(names: set[str], tops: dict[str, set[str]]) -> set[str]:
    """The HEAVY packages that importing ``names`` loads, through the package's module-level imports."""
    seen: set[str] = set()
    todo = list(names)
    while todo:
        parts = todo.pop().split('.')
        for i in range(1, len(parts) + 1):
            name = '.'.join(parts[:i])
            if name not in seen:
                seen.add(name)
                todo.extend(tops.get(name, ()))
    return {n.split('.')[0] for n in seen} & HEAVY


def _needless_local_imports() -> dict[str, list[str]]:
    parsed = {_module(p): (p, *_top_and_local(p)) for p in sorted(ROOT.rglob('*.py'))}
    tops = {m: top for m, (_, top, _) in parsed.items()}
    out: dict[str, list[str]] = {}
    for m, (path, top, local) in parsed.items():
        have = _heavy(top | {m}, tops)
        for fn, node in local:
            targets = _names(path, node)
            if any(t.split('.')[0] == 'walkassist_ros' for t in targets) and not _heavy(targets, tops) - have:
                out.setdefault(m, []).append(f'{m}.{fn}: {ast.unparse(node)}')
    return out


def test_function_local_imports_only_defer_a_heavy_dependency() -> None:
    """An import of the package's own modules inside a function keeps a HEAVY package out of start-up, or it is hoisted.

    The module graph has no cycle counting function-local imports (above), so none is there to dodge one; this
    checks none is there for no reason at all.
    """
    needless = [line for _, lines in sorted(_needless_local_imports().items()) for line in lines]
    assert not needless, 'hoist these imports to module level:\n' + '\n'.join(needless)


def test_the_local_import_checker_finds_a_needless_one() -> None:
    """A planted function-local import of a light module of the package is found (the checker can fail)."""
    planted = ROOT / 'control' / '_planted_for_test.py'
    planted.write_text('def f():\n    from walkassist_ros.control import errors\n    return errors\n', encoding='utf-8')
    try:
        with pytest.raises(AssertionError, match='_planted_for_test.f'):
            test_function_local_imports_only_defer_a_heavy_dependency()
    finally:
        planted.unlink()
