"""Diagnostics of the nodes: levels, one /diagnostics publisher per node, stable messages, a heartbeat."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from operator import is_
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header

from walkassist_ros.nodes import topics

__all__ = ['DIAGNOSTICS_QOS', 'ERROR', 'OK', 'STALE', 'WARN', 'Diagnostics', 'make_status']

OK: bytes = DiagnosticStatus.OK
WARN: bytes = DiagnosticStatus.WARN
ERROR: bytes = DiagnosticStatus.ERROR
STALE: bytes = DiagnosticStatus.STALE
_LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}
_new = object.__new__
#: What the messages' constructors set (ROS_PYTHON_CHECK_FIELDS), for the messages built without them.
_CHECK_FIELDS: bool = KeyValue()._check_fields


#: /diagnostics: reliable, keep the last 10, volatile (as diagnostic_updater does).
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)


def make_status(name: str, level: bytes, message: str, values: Mapping[str, Any] | None = None,
                hardware_id: str = '') -> DiagnosticStatus:
    """A DiagnosticStatus; values become KeyValue strings (floats with 6 significant digits).

    The messages are filled through their slots (as the bag layer's decoder builds its
    messages): the constructors' keyword handling and setters cost more than the formatting.
    """
    kvs = []
    for key, value in (values or {}).items():
        kv = _new(KeyValue)
        kv._check_fields = _CHECK_FIELDS
        kv._key = str(key)
        kv._value = f'{value:.6g}' if isinstance(value, float) else str(value)
        kvs.append(kv)
    status = _new(DiagnosticStatus)
    status._check_fields = _CHECK_FIELDS
    status._level, status._name, status._message, status._hardware_id = level, name, message, hardware_id
    status._values = kvs
    return status


def _same_state(a: tuple[bytes, str, Mapping[str, Any] | None], b: tuple[bytes, str, Mapping[str, Any] | None]
                ) -> bool:
    """Whether two (level, message, values) states print as the same status (equal values of the same types)."""
    if a[0] != b[0] or a[1] != b[1] or a[2] != b[2]:
        return False
    if a[2] is None or b[2] is None:
        return True
    other = b[2]
    return all(map(is_, map(type, a[2].values()), map(type, map(other.__getitem__, a[2]))))


class Diagnostics:
    """The node's statuses on /diagnostics, named ``'<node>: <what>'``, published on change and each period.

    As diagnostic_updater does: each status has a ``hardware_id`` (the one given, else the node's
    name), and a timer on the node's clock publishes all statuses every ``period`` s (1 s,
    diagnostic_updater's default), besides the publications on change, so that a late listener or
    diagnostic_aggregator sees every status within a period and never marks a quiet node stale.
    On simulated time the period is simulated too (deterministic under replay). ``period=None``:
    no timer, for a node whose own timer calls ``publish()`` once a second.

    ``set`` is cheap when nothing changed (no message is built until ``publish``), so a node
    may call it at its sample rate. Messages are meant to be stable (a reason, not a
    measurement: ages and counts go in ``values``), and faults stay readable even when they
    are not: a change of level publishes at once, a change of message at the same level only
    if the last publication is ``min_interval`` [s, wall] old, else it goes out with the next
    ``set`` or ``publish`` after that; such a change is also logged at most once per
    ``log_interval`` [s, wall] per status (level changes are always logged). Both wall
    intervals are measured with :attr:`clock` (``time.monotonic``, s); a replay sets a clock
    that stands still, so that its /diagnostics do not depend on the machine's speed.
    """

    def __init__(self, node: Node, hardware_id: str = '', *, min_interval: float = 0.1,
                 log_interval: float = 5.0, period: float | None = 1.0) -> None:
        """Create the /diagnostics publisher of ``node`` and its ``period`` [s] timer."""
        self._node = node
        self._hardware_id = hardware_id or node.get_name()
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._state: dict[str, tuple[bytes, str, Mapping[str, Any] | None]] = {}
        self._min_interval = min_interval
        self._log_interval = log_interval
        self._last_publish = -math.inf
        self._pending = False
        self._logged: dict[str, float] = {}
        #: Each status's message as last built, with the state it was built from (reused while that stands).
        self._built: dict[str, tuple[tuple[bytes, str, Mapping[str, Any] | None], DiagnosticStatus]] = {}
        #: The wall clock of the rate and log limits, s.
        self.clock: Callable[[], float] = time.monotonic
        #: Publications made and changes that waited for the rate limit.
        self.published = 0
        self.deferred = 0
        if period is not None:
            if not (math.isfinite(period) and period > 0.0):
                msg = f'diagnostics period must be > 0 s, got {period!r}'
                raise ValueError(msg)
            node.create_timer(period, self.publish)

    @property
    def hardware_id(self) -> str:
        """The hardware_id of every status."""
        return self._hardware_id

    def name(self, what: str) -> str:
        """The status name for ``what``."""
        return f'{self._node.get_name()}: {what}'

    def set(self, what: str, level: bytes, message: str, values: Mapping[str, Any] | None = None) -> bool:
        """Keep the status of ``what``; publish if its level or message changed (rate-limited, see the class)."""
        old = self._state.get(what)
        self._state[what] = (level, message, dict(values) if values else None)
        changed = old is None or old[0] != level or old[1] != message
        now = self.clock()
        if changed:
            if old is None or old[0] != level or now - self._last_publish >= self._min_interval:
                self.publish()
            else:
                self._pending = True
                self.deferred += 1
            self._log(what, old, level, message, now)
        elif self._pending and now - self._last_publish >= self._min_interval:
            self.publish()
        return changed

    def _log(self, what: str, old: tuple[bytes, str, Any] | None, level: bytes, message: str, now: float) -> None:
        same_level = old is not None and old[0] == level
        if same_level and now - self._logged.get(what, -math.inf) < self._log_interval:
            return
        if level in (WARN, ERROR):
            self._logged[what] = now
            self._node.get_logger().warning(f'{what}: {_LEVEL_NAMES[level]} {message}')
        elif old is not None and old[0] in (WARN, ERROR, STALE):
            self._logged[what] = now
            self._node.get_logger().info(f'{what}: recovered ({message})')

    def level(self, what: str) -> bytes | None:
        """Current level of ``what`` (None if never set)."""
        state = self._state.get(what)
        return None if state is None else state[0]

    def message(self, what: str) -> str | None:
        """Current message of ``what`` (None if never set)."""
        state = self._state.get(what)
        return None if state is None else state[1]

    def statuses(self) -> list[DiagnosticStatus]:
        """All current statuses as messages, a status whose level, message and values stand as last built reused.

        Most statuses do not change from one publication to the next (once a second and on
        change); building one costs some 10 us (a KeyValue per value). A value counts as the
        same only if it is equal and of the same type (``True`` and ``1`` print differently). The
        messages are shared with the publications: read them, do not change them.
        """
        out = []
        built = self._built
        for what, state in self._state.items():
            old = built.get(what)
            if old is not None and (old[0] is state or _same_state(old[0], state)):
                out.append(old[1])
                continue
            level, message, values = state
            status = make_status(self.name(what), level, message, values, self._hardware_id)
            built[what] = (state, status)
            out.append(status)
        return out

    def publish(self) -> None:
        """Publish all statuses in one DiagnosticArray stamped with the node's clock."""
        if not self._state:
            return
        header = _new(Header)  # (through the slots, as make_status builds its messages)
        header._check_fields, header._frame_id = _CHECK_FIELDS, ''
        header._stamp = self._node.get_clock().now().to_msg()
        msg = _new(DiagnosticArray)
        msg._check_fields, msg._header, msg._status = _CHECK_FIELDS, header, self.statuses()
        self._pub.publish(msg)
        self._last_publish = self.clock()
        self._pending = False
        self.published += 1
