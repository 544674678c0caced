"""force_sensor: the handle force sensor at topic level.

Topic side (final): every 1/``rate`` s on the node's clock it reads the newest
sample of its source, checks it (finite, |F| <= ``max_force``), stamps it (the
sample's own stamp, else the node's clock) and publishes ``user_force``
(geometry_msgs/WrenchStamped, force.x N along the heading, frame
``frame_id``). A refused sample is not published (the controller then sees
the force go stale and treats the handles as released). /diagnostics reports
the device silent (no valid sample for ``timeout`` s) or out of range, and OK
again once valid samples come back.

Device side (parameter ``source``): ``can`` (the default when no source object
is handed to the constructor) reads the HandleForce frames of the walker's bus
(:class:`~walkassist_ros.nodes.can_sources.CanForceSource`, bus from the ``bus.*``
parameters or the ``bus`` constructor argument) and publishes each valid frame as
it arrives (the timer then only watches for silence and services the bus faults,
which go to /diagnostics as ``force_sensor: can/<source>``); ``external`` (the
default when a :class:`~walkassist_ros.nodes.sources.ForceSource` is handed to the
constructor, e.g. the mock hardware's in-process sensor) reads that source at ``rate``.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import can

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node

from walkassist_ros.can.protocol import FORCE
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.can_sources import CanAttachment, CanForceSource, bus_param_specs, can_settings
from walkassist_ros.nodes.common import (
    ERROR,
    OK,
    Diagnostics,
    ParamSpec,
    declare_parameters,
    install_validator,
    now_sec,
    run_node,
    to_time_msg,
)
from walkassist_ros.nodes.sources import ForceSample, ForceSource

__all__ = ['ForceSensor', 'main', 'wrench_message']


def wrench_message(force: float, stamp: TimeMsg, frame_id: str = topics.FRAME_BASE) -> WrenchStamped:
    """The ``user_force`` message: force.x = ``force`` [N] (no checks)."""
    msg = WrenchStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.wrench.force.x = float(force)
    return msg


def _specs(external: bool = False) -> list[ParamSpec]:
    """The node's parameters; ``source`` defaults to external when a source object is handed in, else can."""
    return [
        ParamSpec('rate', 200.0, 'rate at which the sensor is read and user_force published', 'Hz', 1.0, 5000.0,
                  read_only=True),
        ParamSpec('timeout', 0.1, 'no valid sample for this long: sensor reported silent', 's', 0.001, 10.0),
        ParamSpec('max_force', 300.0, 'a reading with a larger magnitude is refused as out of range', 'N',
                  1e-3, 1e5),
        ParamSpec('frame_id', topics.FRAME_BASE, 'frame of the published wrench'),
        ParamSpec('source', 'external' if external else 'can', 'where the readings come from: can = the '
                  'HandleForce frames on the bus (bus.*); external = a ForceSource handed to the node in process '
                  '(the mock hardware)', '', choices=('can', 'external'), read_only=True),
        *bus_param_specs(),
    ]


class ForceSensor(Node):
    """The handle force sensor's topic side; see the module docstring."""

    def __init__(self, source: ForceSource | None = None, *, node_name: str = 'force_sensor',
                 bus: can.BusABC | None = None, clock: Callable[[], float] | None = None,
                 **kwargs: Any) -> None:
        """Declare the parameters, open the device side, start the timer.

        ``source``: an external ForceSource; ``bus``: a python-can bus to use with
        ``source: can`` instead of opening one from ``bus.*`` (it stays the caller's);
        ``clock`` [s]: time base of the CAN receive stamps, timeouts and back-offs
        (default: the node's clock). ``kwargs`` go to rclpy's Node (context=, ...).
        Raises ParameterError for bad parameters.
        """
        super().__init__(node_name, **kwargs)
        #: Serialises the timer, the command callback and the CAN wake-ups (MultiThreadedExecutor).
        self._cb_lock = threading.RLock()
        self._specs = _specs(external=source is not None)
        self._p = declare_parameters(self, self._specs)
        install_validator(self, self._specs, on_change=self._p.update)
        self._diag = Diagnostics(self, hardware_id='handle_force_sensor')
        self._can_source: CanForceSource | None = None
        self._can: CanAttachment | None = None
        if self._p['source'] == 'can':
            if source is not None:
                msg = 'parameter source is can but a ForceSource object was handed to the node (use external)'
                raise ParameterError(msg)
            source = self._can_source = CanForceSource(can_settings(self._p, (FORCE,)), bus=bus,
                                                       clock=clock or (lambda: now_sec(self)))
        self._source = source
        self._pub = self.create_publisher(WrenchStamped, topics.USER_FORCE, topics.CONTROL_QOS)
        self._start = now_sec(self)
        self._last_valid: float | None = None
        self._ticks = 0
        #: Counters: samples published / refused (for tests and diagnostics).
        self.counts = {'published': 0, 'refused': 0}
        if source is None:
            self._diag.set('device', ERROR, 'no data source configured')
        self._timer = self.create_timer(1.0 / self._p['rate'], self._on_timer)
        if self._can_source is not None:
            self._can = CanAttachment(self, self._diag, self._can_source.link, self._on_data,
                                      self._cb_lock)

    def destroy_node(self) -> None:
        """Stop the CAN side (Notifier, the bus if the node opened it), then destroy the node."""
        if self._can_source is not None:
            self._can_source.close()
        super().destroy_node()

    def check(self, sample: ForceSample) -> str | None:
        """Why ``sample`` is refused, or None."""
        if not math.isfinite(sample.force):
            return f'force not finite ({sample.force!r})'
        if abs(sample.force) > self._p['max_force']:
            return f'force {sample.force:.4g} N out of range (|F| <= {self._p["max_force"]:.4g} N)'
        return None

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
        sample = self._source.read()
        if sample is None:
            if not from_timer:
                return
            since = self._last_valid if self._last_valid is not None else self._start
            if now - since > self._p['timeout']:
                self._diag.set('device', ERROR, f'sensor silent for more than {self._p["timeout"]:.3f} s')
            return
        reason = self.check(sample)
        if reason is not None:
            self.counts['refused'] += 1
            self._diag.set('device', ERROR, f'reading refused: {reason}', {'refused': self.counts['refused']})
            return
        stamp = sample.stamp if sample.stamp is not None and sample.stamp > 0.0 else now
        if stamp <= 0.0:
            return  # no clock yet (simulated time not started)
        self._pub.publish(wrench_message(sample.force, to_time_msg(stamp), self._p['frame_id']))
        self._last_valid = now
        self.counts['published'] += 1
        self._diag.set('device', OK, 'readings arriving')


def main(args: list[str] | None = None) -> int:
    """Console entry point: ``ros2 run walkassist_ros force_sensor``."""
    return run_node(ForceSensor, args)
