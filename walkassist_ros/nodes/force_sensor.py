"""force_sensor: the handle force sensor at topic level.

Topic side (final): every 1/``rate`` s on the node's clock it reads the newest
sample of its source, checks it (finite, |F| <= ``max_force``), stamps it (the
sample's own stamp, else the node's clock) and publishes ``user_force``
(geometry_msgs/WrenchStamped, force.x N along the heading, frame
``frame_id``). A refused sample is not published (the controller then sees
the force go stale and treats the handles as released). /diagnostics reports
the device silent (no valid sample for ``timeout`` s) or out of range, and OK
again once valid samples come back.

Device side: a :class:`~walkassist_ros.nodes.sources.ForceSource` handed to the
constructor (today the mock hardware's simulated sensor; the CAN issue adds the bus).
"""

from __future__ import annotations

import math
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node

from walkassist_ros.nodes import topics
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


def _specs() -> list[ParamSpec]:
    return [
        ParamSpec('rate', 200.0, 'rate at which the sensor is read and user_force published', 'Hz', 1.0, 5000.0,
                  read_only=True),
        ParamSpec('timeout', 0.1, 'no valid sample for this long: sensor reported silent', 's', 0.001, 10.0),
        ParamSpec('max_force', 300.0, 'a reading with a larger magnitude is refused as out of range', 'N',
                  1e-3, 1e5),
        ParamSpec('frame_id', topics.FRAME_BASE, 'frame of the published wrench'),
        ParamSpec('source', 'external', 'where the readings come from: external = a ForceSource handed to '
                  'the node in process (the mock hardware); the CAN issue adds the bus', '',
                  choices=('external',), read_only=True),
    ]


class ForceSensor(Node):
    """The handle force sensor's topic side; see the module docstring."""

    def __init__(self, source: ForceSource | None = None, *, node_name: str = 'force_sensor',
                 **kwargs: Any) -> None:
        """Declare the parameters, start the timer; ``kwargs`` go to rclpy's Node (context=, ...)."""
        super().__init__(node_name, **kwargs)
        self._specs = _specs()
        self._p = declare_parameters(self, self._specs)
        install_validator(self, self._specs, on_change=self._p.update)
        self._source = source
        self._diag = Diagnostics(self, hardware_id='handle_force_sensor')
        self._pub = self.create_publisher(WrenchStamped, topics.USER_FORCE, topics.CONTROL_QOS)
        self._start = now_sec(self)
        self._last_valid: float | None = None
        self._ticks = 0
        #: Counters: samples published / refused (for tests and diagnostics).
        self.counts = {'published': 0, 'refused': 0}
        if source is None:
            self._diag.set('device', ERROR, 'no data source configured')
        self._timer = self.create_timer(1.0 / self._p['rate'], self._on_timer)

    def check(self, sample: ForceSample) -> str | None:
        """Why ``sample`` is refused, or None."""
        if not math.isfinite(sample.force):
            return f'force not finite ({sample.force!r})'
        if abs(sample.force) > self._p['max_force']:
            return f'force {sample.force:.4g} N out of range (|F| <= {self._p["max_force"]:.4g} N)'
        return None

    def _on_timer(self) -> None:
        now = now_sec(self)
        self._ticks += 1
        if self._ticks % max(1, round(self._p['rate'])) == 0:
            self._diag.publish()  # once a second
        if self._source is None:
            return
        if self._start <= 0.0:
            self._start = now  # simulated time had not started at construction
        sample = self._source.read()
        if sample is None:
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
