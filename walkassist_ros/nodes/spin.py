"""Executors for a graph of nodes in one process, and parameter overrides from the library Config."""

from __future__ import annotations

from typing import Any

import rclpy
from rclpy.executors import Executor, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.parameter import Parameter

from walkassist_ros.control.params import Config
from walkassist_ros.nodes.common import config_param_specs

__all__ = ['EXECUTORS', 'make_executor', 'parameters_of']


EXECUTORS = ('single', 'multi', 'events')


def make_executor(kind: str, context: rclpy.context.Context) -> Executor:
    """An executor on ``context``: 'single' (SingleThreaded), 'multi' (MultiThreaded), 'events' (experimental)."""
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind == 'multi':
        return MultiThreadedExecutor(context=context)
    if kind == 'events':
        from rclpy.experimental.events_executor import EventsExecutor
        return EventsExecutor(context=context)
    msg = f'executor must be one of {", ".join(EXECUTORS)}, got {kind!r}'
    raise ValueError(msg)


def parameters_of(config: Config, **extra: Any) -> list[Parameter]:
    """Parameter overrides that give a node the library ``config`` (+ ``extra`` name=value, dots as '__')."""
    params = [Parameter(s.name, value=s.default) for s in config_param_specs(config)]
    params += [Parameter(k.replace('__', '.'), value=v) for k, v in extra.items()]
    return params
