"""The threads of a bus user, in python-can's style: it receives through a ``can.Notifier`` and may tick.

The bus is the caller's (``can.BusABC``, opened and shut down outside); a
:class:`BusWorker` starts and stops a Notifier on it with its own listeners (a
:class:`CallbackListener`, or a ``canopen.Network``'s), and optionally a thread
that calls a tick function every period. The driver, the CiA 402 master and
both emulators are bus workers.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from typing import Any, Self

import can

__all__ = ['NOTIFIER_TIMEOUT', 'BusWorker', 'CallbackListener']

log = logging.getLogger(__name__)

#: The Notifier's receive timeout [s]: how long stopping it may wait for its thread.
NOTIFIER_TIMEOUT = 0.02


class CallbackListener(can.Listener):
    """A listener that hands every frame, and every receive error, to a callable."""

    def __init__(self, on_message: Callable[[can.Message], None], on_error: Callable[[Exception], None]) -> None:
        """Keep the callables (they must not raise)."""
        self._on_message = on_message
        self._on_error = on_error

    def on_message_received(self, msg: can.Message) -> None:
        """A frame arrived."""
        self._on_message(msg)

    def on_error(self, exc: Exception) -> None:
        """The bus's recv() raised."""
        self._on_error(exc)

    def stop(self) -> None:
        """Nothing to release."""


class BusWorker:
    """A Notifier on the caller's ``bus`` and an optional tick thread; ``stop()`` ends both; a context manager.

    A subclass sets ``bus``, calls :meth:`_init_worker`, and defines ``stop()`` (which calls
    :meth:`_stop_worker`); ``_stop`` is set from the stop on (a wait on it ends early).
    """

    bus: can.BusABC

    def _init_worker(self) -> None:
        self._notifier: can.Notifier | None = None
        self._network: Any = None
        self._ticker: threading.Thread | None = None
        self._stop = threading.Event()

    def _listen(self, listeners: Iterable[can.Listener], network: Any = None) -> None:
        """Receive on the bus with ``listeners`` (a ``canopen.Network``'s, given as ``network``, gets the Notifier)."""
        self._notifier = can.Notifier(self.bus, list(listeners), timeout=NOTIFIER_TIMEOUT)
        self._network = network
        if network is not None:
            network.notifier = self._notifier

    def _start_ticking(self, tick: Callable[[], object], period: float, name: str) -> None:
        """Call ``tick`` every ``period`` s [wall clock] from a thread named ``name`` (once; errors logged)."""
        if self._ticker is not None:
            return
        self._stop.clear()

        def loop() -> None:
            while not self._stop.wait(period):
                try:
                    tick()
                except Exception:
                    log.exception('%s: tick failed', name)

        self._ticker = threading.Thread(target=loop, name=name, daemon=True)
        self._ticker.start()

    def _stop_worker(self) -> None:
        """Stop the tick thread and receiving (the bus itself is not shut down)."""
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(1.0)
            self._ticker = None
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
            if self._network is not None:
                self._network.notifier = None

    def stop(self) -> None:
        """Stop (the bus is not shut down)."""
        self._stop_worker()

    def close(self) -> None:
        """Stop (python-can's name)."""
        self.stop()

    def __enter__(self) -> Self:
        """Context manager: stopped on exit."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop."""
        self.stop()
