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
from collections.abc import Callable
from typing import Any

import can
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import WrenchStamped

from walkassist_ros.can.protocol import FORCE
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.bus_params import bus_param_specs
from walkassist_ros.nodes.can_sources import CanForceSource
from walkassist_ros.nodes.checks import to_time_msg
from walkassist_ros.nodes.params import ParamSpec
from walkassist_ros.nodes.sensor_node import SensorNode
from walkassist_ros.nodes.sources import ForceSource
from walkassist_ros.nodes.spin import run_node
from walkassist_ros.sim.devices import ForceSample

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


class ForceSensor(SensorNode):
    """The handle force sensor's topic side; see the module docstring and :class:`SensorNode`."""

    HARDWARE_ID = 'handle_force_sensor'
    FRAME = FORCE
    MSG_TYPE = WrenchStamped
    TOPIC = topics.USER_FORCE
    CAN_SOURCE = CanForceSource
    SOURCE_NAME = 'ForceSource'

    def __init__(self, source: ForceSource | None = None, *, node_name: str = 'force_sensor',
                 bus: can.BusABC | None = None, clock: Callable[[], float] | None = None,
                 **kwargs: Any) -> None:
        """Declare the parameters, open the device side, start the timer (see :class:`SensorNode`)."""
        super().__init__(source, _specs(external=source is not None), node_name=node_name, bus=bus, clock=clock,
                         **kwargs)

    def check(self, sample: ForceSample) -> str | None:
        """Why ``sample`` is refused, or None."""
        if not math.isfinite(sample.force):
            return f'force not finite ({sample.force!r})'
        if abs(sample.force) > self._p['max_force']:
            return f'force {sample.force:.4g} N out of range (|F| <= {self._p["max_force"]:.4g} N)'
        return None

    def message(self, sample: ForceSample, stamp: float) -> WrenchStamped:
        """The ``user_force`` message of a valid sample stamped ``stamp`` [s]."""
        return wrench_message(sample.force, to_time_msg(stamp), self._p['frame_id'])


def main(args: list[str] | None = None) -> int:
    """Console entry point: ``ros2 run walkassist_ros force_sensor``."""
    return run_node(ForceSensor, args)
