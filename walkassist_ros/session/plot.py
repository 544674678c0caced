"""``walkassist plot``: the figures of ``walkassist sim --plot`` drawn from recorded sessions.

:func:`plot_bag` turns a bag into the arrays of the simulated run
(:func:`walkassist_ros.session.series.session_log`) and draws them with
:func:`walkassist_ros.sim.plots.write_figures`: ``path.png``, ``states.png``,
``torques.png``. With ``compare`` (e.g. the bag ``walkassist replay`` wrote) the second
session is drawn dashed over the first, on the same walk time axis.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from walkassist_ros.control.params import load_config
from walkassist_ros.sim.plots import write_figures

from .series import SessionLog, session_log

__all__ = ['plot_bag']


def plot_bag(bag: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
             compare: str | os.PathLike[str] | None = None, config: Any = None, label: str = 'recorded',
             compare_label: str = 'replayed', progress: Callable[[int, int], None] | None = None
             ) -> tuple[list[Path], SessionLog, SessionLog | None]:
    """Write the three PNG figures of ``bag`` (and ``compare`` over it) into ``out_dir``.

    ``config`` (library Config, default ``config/walkassist.yaml``) gives the terrain that
    shades the path figure and the wheel geometry when wheel_states must be integrated.
    Returns the files (path, states, torques) and the session logs drawn.
    """
    from walkassist_ros.control.terrain import terrain_from_config

    config = config or load_config()
    main = session_log(bag, config=config, progress=progress)
    other = session_log(compare, config=config, t0_ns=main.t0_ns) if compare is not None else None
    terrain = terrain_from_config(config.terrain, config.base_dir)
    title = Path(bag).name + (f' vs {Path(compare).name}' if compare is not None else '')
    files = write_figures(main.log, Path(out_dir), waypoints=main.waypoints or (other.waypoints if other else []),
                          height=terrain.height, title=title, label=label,
                          compare=other.log if other is not None else None, compare_label=compare_label)
    return files, main, other
