"""A recorded session of the node graph (mock_hardware, mpc_controller, planner), for tests and benchmarks."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from walkassist_ros.session.replay.errors import ReplayError

__all__ = ['record_session']


def record_session(path: str | os.PathLike[str], scenario: str = 's_shape', *, until: float | None = None,
                   overwrite: bool = False, config: Any = None, controller: Mapping[str, Any] | None = None,
                   timeout: float = 300.0) -> Path:
    """Record a run of the node graph (mock_hardware, mpc_controller, planner) with the recorder; return the bag.

    :func:`walkassist_ros.session.graph.run_graph` with ``record``: one process, one executor,
    simulated time in lock-step (the mock's /clock), the recorder started first and recording
    /parameter_events too, so the bag carries the controller's parameters. The run ends at the
    planned arrival at the goal or at walk time ``until`` [s]. ``controller``: extra
    mpc_controller parameters (name -> value).
    """
    from rclpy.parameter import Parameter

    from walkassist_ros.session.graph import run_graph

    extra = [Parameter(k, value=v) for k, v in (controller or {}).items()]
    result = run_graph(scenario, config, timeout=timeout, until=until, record=path, record_overwrite=overwrite,
                       controller_overrides=extra, hardware='topics')
    if result.bag is None:
        msg = 'record_session: the run recorded no bag'
        raise ReplayError(msg)
    if until is None and not result.goal_reached:
        msg = f'record_session: {result.message}'
        raise ReplayError(msg)
    return Path(result.bag)
