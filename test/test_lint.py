"""flake8 and pep257 as the ament linters run them (``colcon test`` of an ament_python package does the same).

flake8 through ament_flake8 with setup.cfg's ``[flake8]`` section (this project's style: ruff.toml's
line length 120, ament's own ignores); pep257 through ament_pep257 with the google convention,
which fits the docstrings here (a descriptive summary line, then the body), and for test/ without
the missing-docstring checks, as ament's own convention has them off. The ament-flake8 and
ament-pep257 wheels (requirements.txt) or ROS 2's ament_lint give the linters; skipped without.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: What is linted (relative to the package root).
PACKAGE_PATHS = ('walkassist_ros', 'launch', 'setup.py')
TEST_PATHS = ('test',)
#: Files that other engineers (and the lead) were rewriting when the lint tests came (issue 10); their
#: violations are listed for the lead, who lints them after merging and then empties this tuple.
PENDING: tuple[str, ...] = ()
#: ament's pep257 convention leaves out the missing-docstring checks; kept for the package, off for test/.
_MISSING_DOCSTRINGS = ('D100', 'D101', 'D102', 'D103', 'D104', 'D105', 'D106', 'D107')


@pytest.mark.linter
@pytest.mark.flake8
def test_flake8(monkeypatch: pytest.MonkeyPatch) -> None:
    """ament_flake8 with setup.cfg's [flake8] finds nothing in the package, its tests and launch files."""
    main_with_errors = pytest.importorskip('ament_flake8.main').main_with_errors
    monkeypatch.chdir(ROOT)
    rc, errors = main_with_errors(argv=['--config', 'setup.cfg', *PACKAGE_PATHS, *TEST_PATHS,
                                        '--exclude', *PENDING])
    assert rc == 0, f'{len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.linter
@pytest.mark.pep257
@pytest.mark.parametrize(('paths', 'extra'), [(PACKAGE_PATHS, ()), (TEST_PATHS, ('--add-ignore',
                                                                                 *_MISSING_DOCSTRINGS))],
                         ids=['package', 'tests'])
def test_pep257(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], paths: tuple[str, ...],
                extra: tuple[str, ...]) -> None:
    """ament_pep257, google convention: every docstring of the package (and of the tests) passes."""
    main = pytest.importorskip('ament_pep257.main').main
    monkeypatch.chdir(ROOT)
    rc = main(argv=[*paths, '--convention', 'google', '--exclude', *PENDING, *extra])
    out = capsys.readouterr()
    problems = [line for line in (out.out + out.err).splitlines() if not line.startswith('checking ')]
    assert rc == 0, '\n'.join(problems)


def test_pending_files_exist() -> None:
    """Every file excluded as pending is a file of the tree (a renamed one would escape the linters)."""
    missing = [p for p in PENDING if not (ROOT / p).is_file()]
    assert not missing, missing
