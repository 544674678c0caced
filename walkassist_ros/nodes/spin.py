"""Spinning nodes: executors for a graph in one process, the nodes' ``main``, parameter overrides from a Config.

``run_node(node_cls, args)``: ``rclpy.init(args)``, spin ``node_cls()`` until Ctrl-C or an
external shutdown, destroy and shut down cleanly; ``spin_nodes(nodes, executor, context)`` the
same for several nodes already built (spin_once loops, so that Python threads of the CAN layer run).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config
from walkassist_ros.nodes.params import config_param_specs
from walkassist_ros.rosparams import parse_file
from walkassist_ros.runtime import gc_frozen

__all__ = ['EXECUTORS', 'make_executor', 'parameters_of', 'run_node', 'spin_nodes']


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


def spin_nodes(nodes: Sequence[Node], executor: rclpy.executors.Executor,
               context: rclpy.context.Context | None = None) -> int:
    """Spin ``nodes`` on ``executor`` until Ctrl-C or external shutdown; clean up; return 0.

    A loop of ``spin_once`` with a timeout rather than ``spin()``: rclpy's EventsExecutor holds
    the interpreter lock in ``spin()`` while idle (the CAN nodes' receive threads would never
    run) and does not return on Ctrl-C; the loop works on every executor.
    """
    ctx = context if context is not None else nodes[0].context if nodes else None
    try:
        for node in nodes:
            executor.add_node(node)
        with gc_frozen(collect=True):  # the start-up objects out of the collector's passes (no long pauses)
            while ctx is None or ctx.ok():
                try:
                    executor.spin_once(timeout_sec=0.1)
                except Exception:
                    if ctx is not None and not ctx.ok():
                        break  # shut down (Ctrl-C) while taking a message: that is the way out
                    raise
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        if context is None:
            rclpy.try_shutdown()
        else:
            rclpy.try_shutdown(context=context)
    return 0


def run_node(node_cls: Callable[..., Node], args: Sequence[str] | None = None,
             executor_cls: Callable[..., rclpy.executors.Executor] = SingleThreadedExecutor) -> int:
    """``main()`` of a node: rclpy.init(args), spin ``node_cls()``, clean shutdown; exit code.

    The node script's error boundary: a bad input (a parameter file rcl cannot parse, a
    parameter the node refuses, an invalid name) is one line on stderr and exit code 2;
    an unexpected error is one line with the hint ``--verbose for the traceback`` (the
    traceback follows when ``--verbose`` is among the arguments before ``--ros-args``),
    exit code 1.
    """
    import re
    import sys
    import traceback

    import rclpy.exceptions
    from rclpy._rclpy_pybind11 import RCLError

    argv = list(sys.argv[1:] if args is None else args)
    verbose = '--verbose' in (argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv)
    name = re.sub(r'(?<!^)(?=[A-Z])', '_', getattr(node_cls, '__name__', 'node')).lower()

    def fail(text: str, code: int) -> int:
        if verbose and code == 1:
            traceback.print_exc()
        text = ' '.join(re.sub(r', at \S+:\d+', '', text).split())
        hint = ' (--verbose for the traceback)' if code == 1 and not verbose else ''
        print(f'{name}: {"error" if code == 2 else "internal error"}: {text}{hint}', file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return code

    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    for i, arg in enumerate(ros_args[:-1]):
        if arg == '--params-file':  # parsed here first: rcl would log a second line about it

            try:
                parse_file(ros_args[i + 1])
            except ParameterError as err:
                return fail(f'cannot start: {err}', 2)
    try:
        rclpy.init(args=None if args is None else list(args))
    except RCLError as err:
        return fail(f'cannot start: {err}', 2)
    try:
        node = node_cls()
    except (ParameterError, rclpy.exceptions.ParameterException, rclpy.exceptions.InvalidParameterException,
            rclpy.exceptions.InvalidParameterTypeException, rclpy.exceptions.InvalidParameterValueException,
            rclpy.exceptions.NameValidationException) as err:
        return fail(f'cannot start: {err}', 2)
    except Exception as err:  # noqa: BLE001 - the boundary
        return fail(f'cannot start: {type(err).__name__}: {err}', 1)
    try:
        return spin_nodes([node], executor_cls())
    except Exception as err:  # noqa: BLE001 - the boundary
        return fail(f'{type(err).__name__}: {err}', 1)
