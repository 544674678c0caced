"""The node side of a CAN link: wake-ups from the receive thread, fault reports to /diagnostics.

A node with ``source: can`` (wheel_drives, force_sensor, slope_sensor) hooks its
:class:`~walkassist_ros.nodes.bus_link.BusLink` to itself with a :class:`CanAttachment`: on a
new valid reading or fault report it services the link and runs the node's ``on_data`` under
the node's callback lock, either at once in the receive thread (``bus.publish_from:
receive``) or in the node's executor after an :class:`ExecutorWaker` wake-up (``executor``).
Every callback that touches the device side stays serialised by that lock.
:class:`FaultBoard` keeps the link's fault reports
(:class:`~walkassist_ros.can.driver.Fault`) as /diagnostics statuses ``<node>: can/<source>``
(source ``bus``, ``command`` or a device name) with the level and the reason.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from walkassist_ros.can.driver import Fault, Level
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes.bus_link import BusLink, BusReader
from walkassist_ros.nodes.bus_params import PUBLISH_FROM
from walkassist_ros.nodes.diagnostics import ERROR, OK, WARN, Diagnostics

__all__ = ['WAKE_QOS', 'CanAttachment', 'ExecutorWaker', 'FaultBoard', 'close_device_side']

_LEVELS = {Level.OK: OK, Level.WARN: WARN, Level.ERROR: ERROR, Level.STALE: bytes([3])}

log = logging.getLogger(__name__)


#: The wake-up topic of :class:`ExecutorWaker` (node-private, hidden): reliable, keep last 1, volatile.
WAKE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class ExecutorWaker:
    """Run ``callback`` in the node's executor soon, when called from any thread (coalesced).

    On rclpy's Python executors (single, multi-threaded) ``wake()`` hands the callback to
    ``executor.create_task`` (thread-safe there: a lock and the executor's guard condition).
    The experimental EventsExecutor has no guard conditions, and its ``create_task`` blocks
    when called from another thread while ``spin()`` runs; there the waker publishes an
    empty message on the node's hidden topic ``~/_can_wake``, whose subscription runs the
    callback (one local DDS hop). At most one wake-up is pending at a time; before the node
    is on an executor a wake-up is dropped (the node's timer polls anyway). The callback runs
    outside the node's callback groups: the node serialises it with its other callbacks
    itself (a lock, for the MultiThreadedExecutor).
    """

    def __init__(self, node: Any, callback: Callable[[], None]) -> None:
        """Wake ``callback`` on ``node``'s executor."""
        from std_msgs.msg import Empty

        self._node = node
        self._callback = callback
        self._lock = threading.Lock()
        self._pending = False
        self.closed = False
        self._msg = Empty()
        self._pub = node.create_publisher(Empty, '~/_can_wake', WAKE_QOS)
        self._sub = node.create_subscription(Empty, '~/_can_wake', lambda _msg: self._run(), WAKE_QOS)

    def __call__(self) -> None:
        """Ask for a run of the callback (any thread); no-op if one is pending or there is no executor."""
        import rclpy.executors

        with self._lock:
            if self._pending or self.closed:
                return
            self._pending = True
        try:
            ex = self._node.executor
            if ex is None:
                raise RuntimeError('node not on an executor')  # noqa: TRY301
            if isinstance(ex, rclpy.executors.Executor):
                ex.create_task(self._run)
            else:  # the EventsExecutor (C++)
                self._pub.publish(self._msg)
        except Exception:  # noqa: BLE001 - no executor (yet / any more): the timer polls
            with self._lock:
                self._pending = False

    def _run(self) -> None:
        with self._lock:
            self._pending = False
            if self.closed:
                return
        self._callback()


class CanAttachment:
    """The node side of a CAN source: woken by new readings, faults to /diagnostics.

    On a new reading or fault report, :meth:`service` (drain fault reports, retry opening
    the bus) and ``on_data()`` run under :attr:`lock`, which the node also takes in its
    other callbacks: with ``publish_from='receive'`` at once, in the thread that received
    the frame (the WalkerBus Notifier: rclpy publishers may be used from any thread);
    with ``'executor'`` in the node's executor after a wake-up (:class:`ExecutorWaker`).
    The node's timer calls :meth:`service` too.
    """

    def __init__(self, node: Any, diag: Diagnostics, link: BusLink[Any], on_data: Callable[[], None],
                 lock: threading.RLock | None = None, publish_from: str = 'receive') -> None:
        """Hook the link's wake-ups to the node; ``lock``: the node's callback lock."""
        if publish_from not in PUBLISH_FROM:
            msg = f'publish_from must be one of {", ".join(PUBLISH_FROM)}, got {publish_from!r}'
            raise ParameterError(msg)
        self.link = link
        self.board = FaultBoard(diag)
        #: Serialises the node's callbacks that touch the device side (MultiThreadedExecutor).
        self.lock = lock if lock is not None else threading.RLock()
        self._on_data = on_data
        self._closed = False
        #: Wake-ups in the receive thread that raised (e.g. publishing after the context shut down).
        self.receive_failures = 0
        self._waker: ExecutorWaker | None = None
        if publish_from == 'executor':
            self._waker = ExecutorWaker(node, self._woken)
            link.wake = self._waker
        else:
            link.wake = self._woken_here
        self.service()

    def _woken(self) -> None:
        with self.lock:
            if self._closed:
                return
            self.service()
            self._on_data()

    def _woken_here(self) -> None:
        """A wake-up in the receiving thread: never raises into the CAN layer (the first failure is logged)."""
        try:
            self._woken()
        except Exception as err:  # noqa: BLE001 - e.g. the context shut down under a late frame
            self.receive_failures += 1
            if self.receive_failures == 1:
                log.warning('CAN reading not handled in the receive thread (%s: %s); later failures are '
                            'only counted (receive_failures)', type(err).__name__, err)

    def close(self) -> None:
        """No more wake-ups; stop the link."""
        with self.lock:
            self._closed = True
        if self._waker is not None:
            self._waker.closed = True
        self.link.close()

    def service(self) -> None:
        """Retry opening the bus if due; turn the queued fault reports into statuses."""
        with self.lock:
            self.link.try_open()
            for fault in self.link.drain():
                self.board.apply(fault)

    def error_reason(self) -> str | None:
        """Why the link is not healthy (bus not open, ERROR conditions), or None."""
        drv = self.link.driver
        if drv is None:
            return 'CAN bus not open'
        bad = [f for f in drv.active_faults() if f.level >= Level.ERROR]
        if not bad:
            return None
        return 'CAN fault: ' + '; '.join(f'{f.source}/{f.kind}' + (f' {f.frame}' if f.frame else '') for f in bad)


class FaultBoard:
    """The CAN fault reports of a node as /diagnostics statuses ``can/<source>`` (level, reason, values)."""

    def __init__(self, diag: Diagnostics) -> None:
        """Statuses go to ``diag``."""
        self._diag = diag
        self._active: dict[str, dict[tuple[str, str], Fault]] = {}

    def apply(self, fault: Fault) -> None:
        """Record one report and update its source's status."""
        conds = self._active.setdefault(fault.source, {})
        key = (fault.kind, fault.frame)
        if fault.active:
            conds[key] = fault
        else:
            conds.pop(key, None)
        what = f'can/{fault.source}'
        if conds:
            worst = max(conds.values(), key=lambda f: int(f.level))
            text = '; '.join(f.message for f in conds.values())
            self._diag.set(what, _LEVELS.get(worst.level, ERROR), text,
                           {'kind': ','.join(k for k, _ in conds), 'frame': worst.frame, 'count': worst.count})
        else:
            self._diag.set(what, OK, fault.message, {'kind': fault.kind, 'frame': fault.frame})

    def active(self) -> list[Fault]:
        """The conditions in force, as last reported."""
        return [f for conds in self._active.values() for f in conds.values()]


def close_device_side(attachment: CanAttachment | None, source: BusReader | None) -> None:
    """Stop a node's CAN side at destroy: no more wake-ups (a late frame's does nothing), then the link stops."""
    if attachment is not None:
        attachment.close()
    elif source is not None:
        source.close()
