"""The fault model of the drive backends: conditions that begin, repeat and clear after a back-off.

* a condition is keyed by (source, kind, frame); source is a device name or
  ``'bus'``; its level follows diagnostic_msgs (WARN 1, ERROR 2);
* it is reported when it begins (:class:`Fault` with ``active=True``), again at
  most once per ``report_interval`` while it keeps occurring (with the count),
  and when it clears (``active=False``), through the ``on_fault`` callback and
  the ``faults`` queue;
* it clears only after the evidence of health has lasted its back-off: e.g. a
  device that timed out must deliver good frames for ``backoff`` seconds
  before its readings count as valid again. The back-off starts at
  ``backoff_initial`` and doubles (up to ``backoff_max``) each time the same
  condition returns within ``backoff_max`` of clearing.

:class:`FaultTracker` holds the conditions for both drive backends (the DBC
driver :class:`~walkassist_ros.can.driver.WalkerBus` and the CiA 402 master
:class:`~walkassist_ros.can.cia402.Cia402Master`), with their common receive
guard (nothing on a receive path raises) and their send-failure back-off.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

__all__ = ['BUS', 'Condition', 'Fault', 'FaultTracker', 'Level']

log = logging.getLogger(__name__)

#: The source name of bus-wide conditions.
BUS = 'bus'


class Level(IntEnum):
    """Fault levels, the values of diagnostic_msgs/DiagnosticStatus."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True, slots=True)
class Fault:
    """One report: a condition began or occurs again (``active``), or cleared (``not active``, level OK)."""

    time: float
    source: str
    kind: str
    level: Level
    message: str
    active: bool
    frame: str = ''
    #: Occurrences folded into this report (since the previous one).
    count: int = 1


@dataclass
class Condition:
    """A condition in force: its key, level and text, since when [s], its back-off [s] and the health seen."""

    source: str
    kind: str
    frame: str
    level: Level
    message: str
    since: float
    backoff: float
    #: Time from which health has been seen without the problem recurring (None: still failing).
    good_since: float | None = None
    last_report: float = 0.0
    unreported: int = 0
    #: Evidence clears it after 0 s instead of the back-off (the back-off acts elsewhere).
    immediate: bool = False
    #: An ERROR makes the source's readings invalid (False: a drive status, the measurement itself is good).
    invalidates: bool = True


class FaultTracker:
    """The condition model of the module doc (begin, repeat at most once per report interval, clear after back-off).

    A subclass sets ``config`` (``backoff_initial``, ``backoff_factor``, ``backoff_max``,
    ``report_interval`` [s]), ``on_fault``, ``on_update``, ``clock`` [s], ``faults`` (a queue),
    ``stats`` (with ``faults_dropped`` and ``tx_failed``) and calls :meth:`_init_tracker`.
    """

    config: Any
    on_fault: Callable[[Fault], None] | None
    on_update: Callable[..., None] | None
    clock: Callable[[], float]
    faults: queue.Queue[Fault]
    stats: dict[str, int]

    def _init_tracker(self) -> None:
        self._lock = threading.RLock()
        self._flush_lock = threading.Lock()
        self._pending: list[Fault] = []
        self._conditions: dict[tuple[str, str, str], Condition] = {}
        self._history: dict[tuple[str, str, str], tuple[float, float]] = {}
        #: No send is tried before this time [s] (the back-off of a failed send).
        self._retry_at = -float('inf')

    # ----------------------------------------------------------------- conditions

    def _occur(self, now: float, source: str, kind: str, level: Level, message: str, frame: str = '',
               *, quiet_clears: bool = False, immediate: bool = False, invalidates: bool = True) -> Condition:
        """The problem (source, kind, frame) happened now: begin or repeat its condition."""
        key = (source, kind, frame)
        c = self._conditions.get(key)
        if c is None:
            backoff = self.config.backoff_initial
            hist = self._history.get(key)
            if hist is not None and now - hist[1] < self.config.backoff_max:
                backoff = min(self.config.backoff_max, hist[0] * self.config.backoff_factor)
            c = Condition(source, kind, frame, level, message, now, backoff, immediate=immediate,
                          invalidates=invalidates)
            self._conditions[key] = c
            c.last_report = now
            self._pending.append(Fault(now, source, kind, level, message, True, frame, 1))
        else:
            c.message = message
            c.level = max(c.level, level)
            c.unreported += 1
            if now - c.last_report >= self.config.report_interval:
                self._pending.append(Fault(now, source, kind, c.level, message, True, frame, c.unreported))
                c.last_report = now
                c.unreported = 0
        c.good_since = now if quiet_clears else None
        return c

    def _evidence(self, now: float, pred: Callable[[Condition], bool]) -> None:
        """Health seen now for every condition ``pred`` selects."""
        for c in self._conditions.values():
            if c.good_since is None and pred(c):
                c.good_since = now

    def _settle(self, now: float) -> None:
        """Clear the conditions whose evidence of health has lasted their back-off."""
        done = [k for k, c in self._conditions.items()
                if c.good_since is not None and now - c.good_since >= (0.0 if c.immediate else c.backoff)]
        for key in done:
            c = self._conditions.pop(key)
            self._history[key] = (c.backoff, now)
            msg = f'recovered: {c.message} (lasted {now - c.since:.3f} s, back-off {c.backoff:.3g} s)'
            self._pending.append(Fault(now, c.source, c.kind, Level.OK, msg, False, c.frame, 0))

    def _command_checks(self, now: float, bad: bool, bad_text: str, clamped: bool, clamped_text: str) -> None:
        """The torque command's own conditions: non-finite (ERROR) and beyond the range (WARN), or their health."""
        if bad:
            self._occur(now, 'command', 'non_finite', Level.ERROR, bad_text)
        else:
            self._evidence(now, lambda c: c.source == 'command' and c.kind == 'non_finite')
        if clamped:
            self._occur(now, 'command', 'range', Level.WARN, clamped_text)
        else:
            self._evidence(now, lambda c: c.source == 'command' and c.kind == 'range')

    def _send_failed(self, now: float, text: str) -> None:
        """A send failed (with the lock): ERROR ``send_failed``, its back-off grown, no send before it has passed."""
        self.stats['tx_failed'] += 1
        c = self._conditions.get((BUS, 'send_failed', ''))
        if c is not None:
            c.backoff = min(self.config.backoff_max, c.backoff * self.config.backoff_factor)
        c = self._occur(now, BUS, 'send_failed', Level.ERROR, text, immediate=True)
        self._retry_at = now + c.backoff

    # ----------------------------------------------------------------- receive guard, dispatch

    def _receive_guarded(self, handle: Callable[..., tuple[str, Any] | None], *args: Any,
                         can_id: int | None = None) -> None:
        """``handle(*args, now)`` under the lock, never raising; then the reports and the reading it returns."""
        update = None
        try:
            with self._lock:
                update = handle(*args, self.clock())
        except Exception as exc:  # noqa: BLE001 - the receive path must never raise
            where = 'a frame' if can_id is None else f'0x{can_id:03X}'
            try:
                with self._lock:
                    self._occur(self.clock(), BUS, 'internal', Level.ERROR,
                                f'receive path failed on {where}: {type(exc).__name__}: {exc}')
            except Exception:
                log.exception('CAN receive path failed')
        self._flush()
        if update is not None and self.on_update is not None:
            try:
                self.on_update(*update)
            except Exception:
                log.exception('CAN on_update callback failed')

    def _flush(self) -> None:
        """Hand the pending reports to the queue and the callback, in order, one thread at a time (without the lock)."""
        with self._flush_lock:
            with self._lock:
                pending, self._pending = self._pending, []
            self._dispatch(pending)

    def _dispatch(self, pending: list[Fault]) -> None:
        for f in pending:
            if f.active:
                log.warning('CAN fault %s/%s %s: %s', f.source, f.kind, f.frame, f.message)
            else:
                log.info('CAN %s/%s %s: %s', f.source, f.kind, f.frame, f.message)
            while True:
                try:
                    self.faults.put_nowait(f)
                    break
                except queue.Full:
                    try:
                        self.faults.get_nowait()
                        self.stats['faults_dropped'] += 1
                    except queue.Empty:
                        pass
            if self.on_fault is not None:
                try:
                    self.on_fault(f)
                except Exception:
                    log.exception('CAN on_fault callback failed')

    # ----------------------------------------------------------------- for callers

    def active_faults(self) -> list[Fault]:
        """The conditions in force now, as reports (for a periodic /diagnostics status)."""
        with self._lock:
            return [Fault(c.since, c.source, c.kind, c.level, c.message, True, c.frame, 1)
                    for c in self._conditions.values()]

    def healthy(self) -> bool:
        """No ERROR condition anywhere (bus, send path, every watched device)."""
        with self._lock:
            return not any(c.level >= Level.ERROR for c in self._conditions.values())

    def drain_faults(self) -> list[Fault]:
        """Every report queued since the last drain."""
        out = []
        while True:
            try:
                out.append(self.faults.get_nowait())
            except queue.Empty:
                return out
