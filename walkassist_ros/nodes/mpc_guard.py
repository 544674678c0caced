"""mpc_controller's guard on its callbacks: an exception in one gives the safe state and a diagnostic, not a dead node.

:class:`CallbackGuard` is a mixin of :class:`~walkassist_ros.nodes.mpc_controller.MpcController`.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import Any

from walkassist_ros.control.guidance import GainSchedule
from walkassist_ros.control.law import TorqueCommand
from walkassist_ros.control.odometry import WheelGyroOdometry
from walkassist_ros.nodes.checks import now_sec, to_time_msg
from walkassist_ros.nodes.diagnostics import ERROR, Diagnostics

__all__ = ['CallbackGuard']


class CallbackGuard:
    """Every callback of the controller wrapped (a mixin: see the module docstring)."""

    # the node's state the safe state sets (MpcController)
    diagnostics: Diagnostics
    _lock: threading.Lock
    _odom: WheelGyroOdometry
    _schedule: GainSchedule
    _hold_at_rest: bool
    _fault_gain: float
    _errors: int
    _error_in_period: bool
    _command: Callable[..., TorqueCommand]
    get_logger: Callable[[], Any]

    def _guarded(self, what: str, callback: Any) -> Any:
        """``callback`` wrapped so that an exception gives the safe state and a diagnostic, not a dead node."""
        @functools.wraps(callback)
        def run(*args: Any) -> None:
            try:
                callback(*args)
            except Exception as err:  # noqa: BLE001 - the node must go on, whatever the bug
                self._internal_error(what, err)
        return run

    def _internal_error(self, what: str, err: Exception) -> None:
        """Safe state after a failed callback: brake with the fault gain and hold until the next good step."""
        self._errors += 1
        self._error_in_period = True
        self.get_logger().debug(f'{what} callback failed: {err!r}')
        self.diagnostics.set('internal', ERROR, f'{what} callback failed ({type(err).__name__}): brake and hold '
                                                'until the next good guidance step',
                             {'error': str(err)[:200], 'errors': self._errors})
        try:
            with self._lock:
                self._schedule = GainSchedule(brake=self._fault_gain, hold=True)
                self._hold_at_rest = True
                now = now_sec(self)
                self._command(now, to_time_msg(max(now, 0.0)), self._odom.wheel_speeds, fault=True)
        except Exception as again:  # noqa: BLE001 - nothing more to do here; the drives' timeouts hold
            self.get_logger().debug(f'safe command failed too: {again!r}')
