"""Tests of walkassist_ros.sim.plots."""

from __future__ import annotations

import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from walkassist_ros.sim.plots import write_figures

pytest.importorskip('matplotlib')

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
NAMES = ('path.png', 'states.png', 'torques.png')
WAYPOINTS: list[tuple[float, float, float]] = [
    (1.5, 1.5, np.pi / 4),
    (4.5, 4.5, np.pi / 4),
    (6.0, 6.0, np.pi / 2),
]


def slope(y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Slope height z(y) [m] of the paper's simulations."""
    return 0.3 / (1.0 + np.exp(-2.0 * (np.asarray(y) - 3.0)))


def s_curve_log(duration: float = 30.0, dt: float = 0.25, phase: float = 0.0) -> dict[str, Any]:
    """A 30 s S-curve from (0 m, 0 m, pi/2 rad) to (6 m, 6 m, pi/2 rad)."""
    t = np.arange(0.0, duration + dt / 2, dt)
    s = t / duration
    x = 3.0 * (1.0 - np.cos(np.pi * s)) + phase
    y = 6.0 * s
    dx, dy = np.gradient(x, t), np.gradient(y, t)
    theta = np.unwrap(np.arctan2(dy, dx))
    force = 10.0 * (1.0 + 0.1 * np.sin(np.pi * t / 2.0))
    omega = np.gradient(theta, t)
    return {
        't': t,
        'x': x,
        'y': y,
        'z': slope(y),
        'theta': theta,
        'v': np.hypot(dx, dy),
        'omega': omega,
        'tau_r': 0.5 - 0.3 * omega + 0.05 * np.sin(np.pi * t / 2.0),
        'tau_l': 0.5 + 0.3 * omega + 0.05 * np.sin(np.pi * t / 2.0),
        'K_r': 2.0 + np.clip(omega, 0.0, None),
        'K_l': 2.0 + np.clip(-omega, 0.0, None),
        'F': force,
    }


def assert_pngs(paths: list[Path], out_dir: Path, prefix: str = '') -> None:
    """Assert that paths are the three decodable PNG figures in out_dir."""
    from matplotlib.image import imread

    assert [p.name for p in paths] == [prefix + n for n in NAMES]
    for p in paths:
        assert p.parent == out_dir
        data = p.read_bytes()
        assert data[:8] == PNG_SIGNATURE
        assert len(data) > 1000
        image = imread(p)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100


def test_writes_three_pngs(tmp_path: Path) -> None:
    """A full log writes path, states and torques PNGs that decode."""
    paths = write_figures(s_curve_log(), tmp_path, waypoints=WAYPOINTS, height=slope,
                          title='S-shaped guidance')
    assert_pngs(paths, tmp_path)


def test_with_compare_and_planned_path(tmp_path: Path) -> None:
    """A compare log and a 3-column planned path are drawn without error."""
    log = s_curve_log()
    planned = np.column_stack((log['x'], log['y'], log['theta']))
    paths = write_figures(log, tmp_path, waypoints=WAYPOINTS, height=slope, path_xy=planned,
                          compare=s_curve_log(phase=0.1), compare_label='replayed',
                          label='recorded')
    assert_pngs(paths, tmp_path)


def test_compare_changes_the_figures(tmp_path: Path) -> None:
    """Drawing a compare log changes every figure's pixels."""
    alone = write_figures(s_curve_log(), tmp_path / 'a', waypoints=WAYPOINTS, height=slope)
    both = write_figures(s_curve_log(), tmp_path / 'b', waypoints=WAYPOINTS, height=slope,
                         compare=s_curve_log(phase=0.3))
    for one, two in zip(alone, both, strict=True):
        assert one.read_bytes() != two.read_bytes()


def test_missing_keys(tmp_path: Path) -> None:
    """Missing keys in log and compare are skipped."""
    log = s_curve_log()
    for key in ('z', 'omega', 'K_r', 'F', 'tau_l'):
        del log[key]
    other = s_curve_log(phase=0.2)
    for key in ('x', 'v', 'K_l', 'K_r'):
        del other[key]
    paths = write_figures(log, tmp_path, waypoints=WAYPOINTS, height=slope, compare=other)
    assert_pngs(paths, tmp_path)


def test_without_time_and_position(tmp_path: Path) -> None:
    """A log without t, x or y still writes all three figures."""
    log = s_curve_log()
    for key in ('t', 'x', 'y', 'theta'):
        del log[key]
    paths = write_figures(log, tmp_path, waypoints=WAYPOINTS)
    assert_pngs(paths, tmp_path)


def test_empty_log_and_no_waypoints(tmp_path: Path) -> None:
    """An empty log with no waypoints writes three placeholder figures."""
    paths = write_figures({}, tmp_path, waypoints=[])
    assert_pngs(paths, tmp_path)


def test_height_none(tmp_path: Path) -> None:
    """Without a height function the path figure has no shading but is written."""
    paths = write_figures(s_curve_log(), tmp_path, waypoints=WAYPOINTS, height=None)
    assert_pngs(paths, tmp_path)


def test_constant_height(tmp_path: Path) -> None:
    """A height function returning a scalar is broadcast over the grid."""
    paths = write_figures(s_curve_log(), tmp_path, waypoints=WAYPOINTS,
                          height=lambda y: np.float64(0.0))  # type: ignore[arg-type, return-value]
    assert_pngs(paths, tmp_path)


def test_mismatched_lengths_and_lists(tmp_path: Path) -> None:
    """Arrays of unequal length or given as lists are trimmed, not fatal."""
    log = s_curve_log()
    log['x'] = log['x'][:-5]
    log['F'] = list(log['F'][:10])
    log['v'] = np.array([])
    paths = write_figures(log, tmp_path, waypoints=WAYPOINTS, height=slope)
    assert_pngs(paths, tmp_path)


def test_out_dir_created_and_prefix(tmp_path: Path) -> None:
    """A missing nested out_dir is created and the prefix starts every name."""
    out_dir = tmp_path / 'nested' / 'figs'
    paths = write_figures(s_curve_log(), out_dir, waypoints=WAYPOINTS, height=slope,
                          prefix='run1_')
    assert out_dir.is_dir()
    assert_pngs(paths, out_dir, prefix='run1_')


def test_bad_waypoints_shape(tmp_path: Path) -> None:
    """Waypoints with fewer than two coordinates raise ValueError."""
    with pytest.raises(ValueError, match='waypoints'):
        write_figures(s_curve_log(), tmp_path, waypoints=[(1.0,), (2.0,)])  # type: ignore[list-item]


def test_missing_matplotlib(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without matplotlib a RuntimeError tells how to install it."""
    monkeypatch.setitem(sys.modules, 'matplotlib', None)
    with pytest.raises(RuntimeError, match='pip install matplotlib'):
        write_figures(s_curve_log(), tmp_path, waypoints=WAYPOINTS)
    assert not any(tmp_path.iterdir())


def test_no_pyplot_figures_left(tmp_path: Path) -> None:
    """No pyplot figure is left open after writing."""
    write_figures(s_curve_log(), tmp_path, waypoints=WAYPOINTS, height=slope)
    pyplot = sys.modules.get('matplotlib.pyplot')
    if pyplot is not None:
        assert pyplot.get_fignums() == []


def test_threads(tmp_path: Path) -> None:
    """Three threads writing figures at the same time all succeed."""

    def work(i: int) -> list[Path]:
        return write_figures(s_curve_log(phase=0.1 * i), tmp_path / str(i), waypoints=WAYPOINTS,
                             height=slope, compare=s_curve_log())

    with ThreadPoolExecutor(max_workers=3) as pool:
        results = list(pool.map(work, range(3)))
    for i, paths in enumerate(results):
        assert_pngs(paths, tmp_path / str(i))
