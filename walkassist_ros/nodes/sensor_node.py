"""The shared body of the force_sensor and slope_sensor nodes (their topic and device sides).

Every 1/``rate`` s on the node's clock a sensor node reads the newest sample of its
source, checks it (:meth:`SensorNode.check`), stamps it (the sample's own stamp,
else the node's clock) and publishes it (:meth:`SensorNode.message`). A refused
sample is not published (the controller then sees the input go stale and makes the
walker safe). /diagnostics reports the device silent (no valid sample for
``timeout`` s) or out of range, and OK again once valid samples come back. With
``source: can`` the node reads its frames from the walker's bus and publishes each
valid frame as it arrives (the timer then only watches for silence and services the
bus faults); with ``source: external`` it reads the source object handed to it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, ClassVar

import can
from rclpy.node import Node

from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.bus_attachment import CanAttachment, close_device_side
from walkassist_ros.nodes.bus_params import can_settings
from walkassist_ros.nodes.checks import now_sec
from walkassist_ros.nodes.diagnostics import ERROR, OK, Diagnostics
from walkassist_ros.nodes.params import ParamSpec, declare_parameters, install_validator

__all__ = ['SampleGate', 'SensorNode']


class SampleGate:
    """Read, silence, refusal and stamping of one source's samples: what the driver and the sensor nodes share.

    :meth:`take` reads the source's newest sample and returns it with its stamp [s] (its
    own, else ``now``), or None: nothing new (from the timer: the status ``key`` ERROR once
    no valid sample came for ``timeout`` s), refused by ``check`` (ERROR with the reason,
    counted in ``counts[counter]``) or no clock yet (simulated time not started).
    :meth:`passed` records a published sample (the status OK).
    """

    def __init__(self, diag: Diagnostics, counts: dict[str, int], *, key: str, silent: str, refused: str,
                 counter: str, ok: str) -> None:
        """Statuses go to ``diag`` as ``key``; ``silent``/``refused``/``ok`` word them."""
        self._diag, self._counts = diag, counts
        self._key, self._silent, self._refused, self._counter, self._ok = key, silent, refused, counter, ok
        #: Node-clock time [s] of the last sample passed on (None: none yet).
        self.last_valid: float | None = None

    def take(self, read: Callable[[], Any], check: Callable[[Any], str | None], now: float, *,
             from_timer: bool, start: float, timeout: float) -> tuple[Any, float] | None:
        """(sample, stamp [s]) of a new valid sample, else None (see the class doc)."""
        sample = read()
        if sample is None:
            if from_timer:
                since = self.last_valid if self.last_valid is not None else start
                if now - since > timeout:
                    self._diag.set(self._key, ERROR, f'{self._silent} for more than {timeout:.3f} s')
            return None
        reason = check(sample)
        if reason is not None:
            self._counts[self._counter] += 1
            self._diag.set(self._key, ERROR, f'{self._refused}: {reason}', {'refused': self._counts[self._counter]})
            return None
        stamp = sample.stamp if sample.stamp is not None and sample.stamp > 0.0 else now
        if stamp <= 0.0:
            return None  # no clock yet (simulated time not started): nothing can be stamped
        return sample, stamp

    def passed(self, now: float, *, report: bool = True) -> None:
        """A sample was published at ``now`` [s]; ``report``: set the status OK."""
        self.last_valid = now
        if report:
            self._diag.set(self._key, OK, self._ok)


class SensorNode(Node):
    """A sensor's topic side over a source; subclasses give the message, the checks and the CAN source."""

    #: hardware_id of the diagnostics, the CAN frame of the device, the published type and topic.
    HARDWARE_ID: ClassVar[str]
    FRAME: ClassVar[str]
    MSG_TYPE: ClassVar[type]
    TOPIC: ClassVar[str]
    #: The source class used with ``source: can`` and the name of the external source type (for errors).
    CAN_SOURCE: ClassVar[Callable[..., Any]]
    SOURCE_NAME: ClassVar[str]

    def __init__(self, source: Any | None, specs: list[ParamSpec], *, node_name: str,
                 bus: can.BusABC | None = None, clock: Callable[[], float] | None = None, **kwargs: Any) -> None:
        """Declare ``specs``, open the device side, start the timer.

        ``source``: an external source; ``bus``: a python-can bus to use with ``source: can``
        instead of opening one from ``bus.*`` (it stays the caller's); ``clock`` [s]: time base
        of the CAN receive stamps, timeouts and back-offs (default: the node's clock).
        ``kwargs`` go to rclpy's Node (context=, ...). Raises ParameterError for bad parameters.
        """
        super().__init__(node_name, **kwargs)
        #: Serialises the timer, the command callback and the CAN wake-ups (MultiThreadedExecutor).
        self._cb_lock = threading.RLock()
        self._specs = specs
        self._p = declare_parameters(self, self._specs)
        install_validator(self, self._specs, on_change=self._p.update)
        self._diag = Diagnostics(self, hardware_id=self.HARDWARE_ID, period=None)  # _timer_tick: 1 Hz
        self._can_source: Any | None = None
        self._can: CanAttachment | None = None
        if self._p['source'] == 'can':
            if source is not None:
                msg = (f'parameter source is can but a {self.SOURCE_NAME} object was handed to the node '
                       '(use external)')
                raise ParameterError(msg)
            source = self._can_source = self.CAN_SOURCE(can_settings(self._p, (self.FRAME,)), bus=bus,
                                                        clock=clock or (lambda: now_sec(self)))
        self._source = source
        self._pub = self.create_publisher(self.MSG_TYPE, self.TOPIC, topics.CONTROL_QOS)
        self._start = now_sec(self)
        self._ticks = 0
        #: Counters: samples published / refused (for tests and diagnostics).
        self.counts = {'published': 0, 'refused': 0}
        self._gate = SampleGate(self._diag, self.counts, key='device', silent='sensor silent',
                                refused='reading refused', counter='refused', ok='readings arriving')
        if source is None:
            self._diag.set('device', ERROR, 'no data source configured')
        self._timer = self.create_timer(1.0 / self._p['rate'], self._on_timer)
        if self._can_source is not None:
            self._can = CanAttachment(self, self._diag, self._can_source.link, self._on_data, self._cb_lock,
                                      publish_from=self._p['bus.publish_from'])

    def destroy_node(self) -> None:
        """Stop the CAN side (Notifier, the bus if the node opened it), then destroy the node."""
        close_device_side(self._can, self._can_source)
        super().destroy_node()

    def check(self, sample: Any) -> str | None:
        """Why ``sample`` is refused, or None."""
        raise NotImplementedError

    def message(self, sample: Any, stamp: float) -> Any:
        """The message to publish for a valid ``sample`` stamped ``stamp`` [s]."""
        raise NotImplementedError

    def _on_timer(self) -> None:
        with self._cb_lock:
            self._timer_tick()

    def _timer_tick(self) -> None:
        now = now_sec(self)
        self._ticks += 1
        if self._ticks % max(1, round(self._p['rate'])) == 0:
            self._diag.publish()  # once a second
        if self._can is not None:
            self._can.service()
        if self._source is None:
            return
        if self._start <= 0.0:
            self._start = now  # simulated time had not started at construction
        self._read(now, from_timer=True)

    def _on_data(self) -> None:
        """A new CAN reading arrived: publish it now (frame rate, low latency)."""
        if self._source is not None:
            self._read(now_sec(self), from_timer=False)

    def _read(self, now: float, from_timer: bool) -> None:
        assert self._source is not None
        got = self._gate.take(self._source.read, self.check, now, from_timer=from_timer, start=self._start,
                              timeout=self._p['timeout'])
        if got is None:
            return
        sample, stamp = got
        self._pub.publish(self.message(sample, stamp))
        self.counts['published'] += 1
        self._gate.passed(now)
