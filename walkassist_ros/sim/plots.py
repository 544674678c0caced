"""Figures of a guidance run, in the style of Figs. 5-10 of the paper.

:func:`write_figures` turns a run log (time series of the walker's state,
wheel torques, brake gains and user force) into three PNG files:

* ``path.png``: the trajectory in the x-y plane over the shaded slope
  height z(y), with the waypoints, their headings, the start and the goal
  (Figs. 5 and 8);
* ``states.png``: x, y, z, theta, v and omega over time (Figs. 6 and 9);
* ``torques.png``: the wheel torques tau_r, tau_l, the brake gains K_r,
  K_l and the user force F over time (Figs. 7 and 10).

A second log (``compare``) can be drawn over the first in every panel, e.g.
to show a replayed run beside a recorded one.  Keys missing from a log are
skipped.  matplotlib is imported lazily, and only :class:`Figure` objects
with an Agg canvas are used (no pyplot), so the function is thread-safe and
leaves no figures behind.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

__all__ = ['write_figures']

_DPI = 120
_MISSING_MPL = 'matplotlib is needed for --plot: pip install matplotlib'

#: (key, y-axis label) of the six panels of ``states.png``.
_STATE_PANELS: tuple[tuple[str, str], ...] = (
    ('x', 'x [m]'),
    ('y', 'y [m]'),
    ('z', 'z [m]'),
    ('theta', r'$\theta$ [rad]'),
    ('v', 'v [m/s]'),
    ('omega', r'$\omega$ [rad/s]'),
)

#: Panels of ``torques.png``: y-axis label and (key, legend name, colour).
_TORQUE_PANELS: tuple[tuple[str, tuple[tuple[str, str, str], ...]], ...] = (
    (r'$\tau$ [N m]', (('tau_r', r'$\tau_r$', 'C0'), ('tau_l', r'$\tau_l$', 'C3'))),
    ('K [N m s/rad]', (('K_r', r'$K_r$', 'C0'), ('K_l', r'$K_l$', 'C3'))),
    ('F [N]', (('F', 'F', 'C2'),)),
)

_MAIN_STYLE: dict[str, Any] = {'linestyle': '-', 'linewidth': 1.6}
_COMPARE_STYLE: dict[str, Any] = {'linestyle': '--', 'linewidth': 1.3, 'alpha': 0.9}


_LOCK = threading.Lock()


def write_figures(
    log: Mapping[str, NDArray[Any]],
    out_dir: Path,
    *,
    waypoints: Sequence[tuple[float, float, float]],
    height: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
    path_xy: NDArray[Any] | None = None,
    title: str = '',
    compare: Mapping[str, NDArray[Any]] | None = None,
    compare_label: str = 'replayed',
    label: str = 'simulated',
    prefix: str = '',
) -> list[Path]:
    """Write ``path.png``, ``states.png`` and ``torques.png`` into ``out_dir``.

    Args:
        log: Equal-length 1-D arrays keyed ``t`` [s], ``x``, ``y``, ``z`` [m],
            ``theta`` [rad], ``v`` [m/s], ``omega`` [rad/s], ``tau_r``,
            ``tau_l`` [N m], ``K_r``, ``K_l`` [N m s/rad] and ``F`` [N]; any
            may be missing, and what is missing is not drawn.  Without ``t``
            the sample index is used as the time axis.
        out_dir: Directory of the figures, created if missing.
        waypoints: Waypoints (x [m], y [m], theta [rad]); the last is the goal.
        height: Slope height z [m] as a function of an array of y [m]; when
            given, it shades the background of the path figure.
        path_xy: Planned static path, an (N, 2) or (N, 3) array whose first
            two columns are x and y [m]; drawn dashed.
        title: Title put on top of every figure.
        compare: A second log of the same form, drawn over ``log`` in every
            panel with a dashed style.
        compare_label: Legend name of ``compare``.
        label: Legend name of ``log``.
        prefix: Prefix of the three file names.

    Returns:
        The paths of the written files, in the order path, states, torques.

    Raises:
        RuntimeError: matplotlib is not installed.
        ValueError: ``waypoints`` or ``path_xy`` has the wrong shape.
    """
    with _LOCK:  # matplotlib's text and font caches are not thread-safe: one drawing at a time
        figure_cls, canvas_cls = _import_matplotlib()
        wps = _as_points(waypoints, 'waypoints')
        planned = None if path_xy is None else _as_points(path_xy, 'path_xy')[:, :2]
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)

        runs: list[tuple[Mapping[str, NDArray[Any]], str, dict[str, Any]]] = [
            (log, label, _MAIN_STYLE)
        ]
        if compare is not None:
            runs.append((compare, compare_label, _COMPARE_STYLE))

        builders: tuple[tuple[str, Callable[[Figure], None]], ...] = (
            ('path.png', lambda fig: _draw_path(fig, runs, wps, height, planned)),
            ('states.png', lambda fig: _draw_states(fig, runs)),
            ('torques.png', lambda fig: _draw_torques(fig, runs)),
        )
        sizes = {'path.png': (7.5, 6.5), 'states.png': (8.0, 11.0), 'torques.png': (8.0, 8.0)}
        written: list[Path] = []
        for name, build in builders:
            fig = figure_cls(figsize=sizes[name], dpi=_DPI)
            try:
                canvas_cls(fig)
                build(fig)
                if title:
                    fig.suptitle(title)
                fig.tight_layout()
                target = out_dir / f'{prefix}{name}'
                fig.savefig(target, dpi=_DPI, format='png')
                written.append(target)
            finally:
                fig.clear()
        return written


def _import_matplotlib() -> tuple[type[Figure], type[FigureCanvasAgg]]:
    """Import matplotlib with the Agg backend; return the Figure and Agg canvas classes."""
    try:
        import matplotlib

        if 'matplotlib.pyplot' not in sys.modules:
            # Do not switch the backend of a caller who already uses pyplot:
            # only Agg canvases are created here, whatever the backend is.
            matplotlib.use('Agg')
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise RuntimeError(_MISSING_MPL) from exc
    return Figure, FigureCanvasAgg


def _as_points(points: Any, name: str) -> NDArray[np.float64]:
    """Return ``points`` as a float (N, >=2) array; (0, 3) when empty."""
    arr = np.asarray(points, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim == 1:
        arr = arr[np.newaxis, :]
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise ValueError(f'{name} must be an (N, 2) or (N, 3) array, got shape {arr.shape}')
    return arr


def _series(run: Mapping[str, NDArray[Any]], key: str) -> NDArray[np.float64] | None:
    """Return ``run[key]`` as a flat float array, or None if missing or unusable."""
    value = run.get(key)
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        return None
    return arr if arr.size else None


def _time_series(
    run: Mapping[str, NDArray[Any]], key: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Return (t, run[key]) trimmed to a common length, or None if key is missing."""
    values = _series(run, key)
    if values is None:
        return None
    t = _series(run, 't')
    if t is None:
        t = np.arange(values.size, dtype=float)
    n = min(t.size, values.size)
    return t[:n], values[:n]


def _time_label(runs: Sequence[tuple[Mapping[str, NDArray[Any]], str, dict[str, Any]]]) -> str:
    """Label of the time axis: t [s], or the sample index when no run has t."""
    if any(_series(run, 't') is not None for run, _, _ in runs):
        return 't [s]'
    return 'sample index'


def _xy(run: Mapping[str, NDArray[Any]]) -> NDArray[np.float64] | None:
    """Return the (N, 2) x-y trajectory of a run, or None if x or y is missing."""
    x, y = _series(run, 'x'), _series(run, 'y')
    if x is None or y is None:
        return None
    n = min(x.size, y.size)
    return np.column_stack((x[:n], y[:n]))


def _bounds(groups: Sequence[NDArray[np.float64]]) -> tuple[float, float, float, float]:
    """Return (x0, x1, y0, y1) [m] covering all points with a margin."""
    pts = [g[:, :2] for g in groups if g.size]
    if pts:
        allp = np.concatenate(pts)
        allp = allp[np.all(np.isfinite(allp), axis=1)]
    else:
        allp = np.zeros((0, 2))
    if not allp.size:
        return -1.0, 1.0, -1.0, 1.0
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    margin = max(0.5, 0.1 * float(np.max(hi - lo)))
    return (
        float(lo[0]) - margin,
        float(hi[0]) + margin,
        float(lo[1]) - margin,
        float(hi[1]) + margin,
    )


def _heading_arrows(
    ax: Axes, pts: NDArray[np.float64], length: float, color: str, zorder: int
) -> None:
    """Draw arrows of ``length`` [m] along the headings pts[:, 2] [rad] at pts[:, :2]."""
    if pts.shape[1] < 3 or not pts.size:
        return
    ax.quiver(
        pts[:, 0],
        pts[:, 1],
        length * np.cos(pts[:, 2]),
        length * np.sin(pts[:, 2]),
        angles='xy',
        scale_units='xy',
        scale=1.0,
        color=color,
        width=0.006,
        zorder=zorder,
    )


def _draw_path(
    fig: Figure,
    runs: Sequence[tuple[Mapping[str, NDArray[Any]], str, dict[str, Any]]],
    wps: NDArray[np.float64],
    height: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None,
    planned: NDArray[np.float64] | None,
) -> None:
    """Draw the x-y trajectory over the shaded slope (Figs. 5 and 8)."""
    ax = fig.add_subplot(1, 1, 1)
    trajs = [(_xy(run), name, style) for run, name, style in runs]
    groups = [tr for tr, _, _ in trajs if tr is not None] + [wps]
    if planned is not None:
        groups.append(planned)
    x0, x1, y0, y1 = _bounds(groups)

    if height is not None:
        xs = np.linspace(x0, x1, 120)
        ys = np.linspace(y0, y1, 120)
        zs = np.broadcast_to(np.asarray(height(ys), dtype=float), ys.shape)
        grid = np.broadcast_to(zs[:, np.newaxis], (ys.size, xs.size))
        mesh = ax.pcolormesh(xs, ys, grid, shading='auto', cmap='YlOrBr', alpha=0.75, zorder=0)
        cbar = fig.colorbar(mesh, ax=ax, shrink=0.85, pad=0.02)
        cbar.set_label('z [m]')

    if planned is not None and planned.size:
        ax.plot(planned[:, 0], planned[:, 1], color='0.35', linestyle='--', linewidth=1.2,
                label='planned path', zorder=2)

    colors = ('C0', 'C3')
    for (traj, name, style), color in zip(trajs, colors, strict=False):
        if traj is None:
            continue
        ax.plot(traj[:, 0], traj[:, 1], color=color, label=name, zorder=3, **style)

    span = max(x1 - x0, y1 - y0)
    arrow = 0.06 * span
    if wps.size:
        ax.plot(wps[:, 0], wps[:, 1], linestyle='none', marker='o', markersize=7,
                markerfacecolor='white', markeredgecolor='k', label='waypoints', zorder=4)
        _heading_arrows(ax, wps, arrow, 'k', zorder=5)
        ax.plot(wps[-1, 0], wps[-1, 1], linestyle='none', marker='*', markersize=16,
                color='crimson', markeredgecolor='k', label='goal', zorder=6)

    start = _start_pose(runs[0][0], planned)
    if start is not None:
        ax.plot(start[0], start[1], linestyle='none', marker='s', markersize=9,
                color='limegreen', markeredgecolor='k', label='start', zorder=6)
        if start.size >= 3:
            _heading_arrows(ax, start[np.newaxis, :], arrow, 'darkgreen', zorder=5)

    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect('equal', adjustable='box')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc='best', fontsize='small', framealpha=0.85)


def _start_pose(
    run: Mapping[str, NDArray[Any]], planned: NDArray[np.float64] | None
) -> NDArray[np.float64] | None:
    """Return the start (x, y[, theta]) of a run, else of the planned path, else None."""
    traj = _xy(run)
    if traj is not None and np.all(np.isfinite(traj[0])):
        theta = _series(run, 'theta')
        if theta is not None and np.isfinite(theta[0]):
            return np.array([traj[0, 0], traj[0, 1], theta[0]], dtype=np.float64)
        start: NDArray[np.float64] = traj[0].copy()
        return start
    if planned is not None and planned.size:
        return planned[0, :2].copy()
    return None


def _draw_states(
    fig: Figure, runs: Sequence[tuple[Mapping[str, NDArray[Any]], str, dict[str, Any]]]
) -> None:
    """Draw x, y, z, theta, v and omega over t in stacked panels (Figs. 6 and 9)."""
    panels = [
        (key, ylabel)
        for key, ylabel in _STATE_PANELS
        if any(_series(run, key) is not None for run, _, _ in runs)
    ]
    if not panels:
        _no_data(fig, _time_label(runs))
        return
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    colors = ('C0', 'C3')
    for ax, (key, ylabel) in zip(axes, panels, strict=True):
        for (run, name, style), color in zip(runs, colors, strict=False):
            series = _time_series(run, key)
            if series is not None:
                ax.plot(*series, color=color, label=name, **style)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    if len(runs) > 1:
        _legend_above(axes[0])
    axes[-1].set_xlabel(_time_label(runs))
    fig.align_ylabels(list(axes))


def _draw_torques(
    fig: Figure, runs: Sequence[tuple[Mapping[str, NDArray[Any]], str, dict[str, Any]]]
) -> None:
    """Draw tau_r, tau_l; K_r, K_l; and F over t (Figs. 7 and 10)."""
    panels = [
        (ylabel, lines)
        for ylabel, lines in _TORQUE_PANELS
        if any(_series(run, key) is not None for run, _, _ in runs for key, _, _ in lines)
    ]
    if not panels:
        _no_data(fig, _time_label(runs))
        return
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (ylabel, lines) in zip(axes, panels, strict=True):
        for run, name, style in runs:
            for key, line_name, color in lines:
                series = _time_series(run, key)
                if series is None:
                    continue
                text = line_name if len(runs) == 1 else f'{line_name} {name}'
                ax.plot(*series, color=color, label=text, **style)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0] and (len(lines) > 1 or len(runs) > 1):
            _legend_above(ax)
    axes[-1].set_xlabel(_time_label(runs))
    fig.align_ylabels(list(axes))


def _legend_above(ax: Axes) -> None:
    """Put the legend of ``ax`` in one row just above it, clear of the curves."""
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(loc='lower right', bbox_to_anchor=(1.0, 1.0), ncol=len(handles),
              fontsize='small', frameon=False, borderaxespad=0.2, handlelength=2.5)


def _no_data(fig: Figure, xlabel: str) -> None:
    """Draw a single empty panel saying that the log has no data for the figure."""
    ax = fig.add_subplot(1, 1, 1)
    ax.text(0.5, 0.5, 'no data in the log', ha='center', va='center', transform=ax.transAxes)
    ax.set_xlabel(xlabel)
