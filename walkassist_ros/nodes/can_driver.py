"""can_driver: the wheel drives at topic level: torque commands in, wheel states out.

Topic side (final): subscribes ``wheel_torque_cmd`` (sensor_msgs/JointState,
effort N m per wheel by name; a 2-entry ``position`` asks for the holding
brake), checks each command (names, finite, stamped and fresh), clips it to
``torque_limit`` and hands it to the drives; a command watchdog gives zero
torque and the holding brake when no valid command came for
``command_timeout`` s. Publishes ``wheel_states`` (position rad, velocity
rad/s, effort N m applied) from the drives' feedback, checked (finite, speed
within ``max_wheel_speed``), and reports on /diagnostics: command timeout,
invalid commands, silent or out-of-range drives.

Device side (parameter ``source``):

- ``can`` (the default when no drive object is handed to the constructor): the two
  drives on the walker's bus (:class:`~walkassist_ros.nodes.can_sources.CanWheelDrive`;
  bus from the ``bus.*`` parameters, socketcan ``can0`` by default, or the ``bus``
  constructor argument). A wheel_states message is published as soon as both
  drives' feedback frames arrived (position unwrapped from the encoder counts,
  velocity, effort = the last torque sent, zero while the brake is engaged or the
  drive's watchdog tripped; stamps strictly increasing: on sim time a pair whose
  receive time is not newer than the last one, because the node clock follows /clock
  a message late, is held until the clock moves on and stamped then); a valid
  command goes out at once as the two torque frames. Bus faults (error frames / bus-off, a drive silent, malformed frames,
  unknown ids, failed sends, the bus not open) go to /diagnostics as
  ``can_driver: can/<source>`` with level and reason; while any ERROR condition is
  active, or no valid command came for ``command_timeout``, the node is in the
  **safe state** (status ``can_driver: safe_state`` ERROR with the reason): it sends
  zero torque with the holding brake once per DBC command cycle (10 ms) instead of
  the controller's torques, and passes torques on again once the CAN layer has
  cleared the fault after its back-off.
- ``external`` (the default when a :class:`~walkassist_ros.nodes.sources.WheelDrive`
  is handed in, e.g. the mock hardware's in-process drives): read at ``rate``; a
  command timeout sends one zero-torque hold. Without a drive the node reports
  "no drive" and publishes nothing.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import can
from builtin_interfaces.msg import Time as TimeMsg
from rclpy.node import Node
from sensor_msgs.msg import JointState

from walkassist_ros.can.protocol import DRIVES
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.can_sources import CanAttachment, CanWheelDrive, bus_param_specs, can_settings
from walkassist_ros.nodes.common import (
    ERROR,
    OK,
    WARN,
    Diagnostics,
    ParamSpec,
    check_fresh,
    declare_parameters,
    install_validator,
    now_sec,
    run_node,
    to_sec,
    to_time_msg,
)
from walkassist_ros.nodes.sensor_node import SampleGate
from walkassist_ros.nodes.sources import WheelDrive, WheelSample

__all__ = ['CanDriver', 'TorqueRequest', 'joint_state_message', 'main', 'parse_torque_command', 'torque_command']


@dataclass(frozen=True, slots=True)
class TorqueRequest:
    """A checked torque command: tau_r, tau_l [N m], holding brake wanted, stamp [s]."""

    tau_r: float
    tau_l: float
    hold: bool
    stamp: float


def torque_command(stamp: TimeMsg | float, tau_r: float, tau_l: float, hold: bool = False) -> JointState:
    """The ``wheel_torque_cmd`` message: efforts [N m] by wheel name; ``hold`` asks for the holding brake.

    The holding brake is signalled by a 2-entry ``position`` (zeros: no target angle is implied).
    """
    msg = JointState()
    msg.header.stamp = stamp if isinstance(stamp, TimeMsg) else to_time_msg(stamp)
    msg.name = list(topics.WHEEL_NAMES)
    msg.effort = [float(tau_r), float(tau_l)]
    msg.position = [0.0, 0.0] if hold else []
    return msg


def parse_torque_command(msg: JointState) -> TorqueRequest | str:
    """Check a ``wheel_torque_cmd``: a :class:`TorqueRequest`, or the reason it is refused.

    Both wheel names must be present (in any order), with one finite effort each;
    ``position`` is empty (torque) or has one entry per name (holding brake).
    """
    names = list(msg.name)
    effort = list(msg.effort)
    if len(effort) != len(names):
        return f'{len(effort)} efforts for {len(names)} names'
    if len(set(names)) != len(names):
        return f'duplicate joint names {names}'
    index = {}
    for wheel in topics.WHEEL_NAMES:
        if wheel not in names:
            return f'joint {wheel} missing (names {names})'
        index[wheel] = names.index(wheel)
    if len(msg.position) not in (0, len(names)):
        return f'position must be empty (torque) or have {len(names)} entries (hold), got {len(msg.position)}'
    tau = [float(effort[index[w]]) for w in topics.WHEEL_NAMES]
    for wheel, value in zip(topics.WHEEL_NAMES, tau):
        if not math.isfinite(value):
            return f'effort of {wheel} is not finite ({value!r})'
    return TorqueRequest(tau[0], tau[1], len(msg.position) > 0, to_sec(msg.header.stamp))


def joint_state_message(sample: WheelSample, stamp: TimeMsg) -> JointState:
    """The ``wheel_states`` message of a drive sample (no checks)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(topics.WHEEL_NAMES)
    msg.position = [float(v) for v in sample.position]
    msg.velocity = [float(v) for v in sample.velocity]
    msg.effort = [float(v) for v in sample.effort]
    return msg


def clip(value: float, limit: float) -> float:
    """``value`` limited to [-limit, limit]."""
    return max(-limit, min(limit, value))


def _specs(external: bool = False) -> list[ParamSpec]:
    """The node's parameters; ``source`` defaults to external when a drive object is handed in, else can."""
    return [
        ParamSpec('rate', 200.0, 'rate at which drive feedback is read and wheel_states published', 'Hz',
                  1.0, 5000.0, read_only=True),
        ParamSpec('command_timeout', 0.1, 'no valid command for this long: zero torque and holding brake', 's',
                  0.001, 10.0),
        ParamSpec('torque_limit', 10.0, 'largest torque per wheel sent to a drive', 'N m', 1e-6, 1000.0),
        ParamSpec('max_wheel_speed', 60.0, 'feedback with a larger wheel speed is refused as out of range',
                  'rad/s', 1e-3, 1e4),
        ParamSpec('feedback_timeout', 0.1, 'no valid drive feedback for this long: drives reported silent', 's',
                  0.001, 10.0),
        ParamSpec('source', 'external' if external else 'can', 'where the drives are: can = the DriveR/DriveL '
                  'frames on the bus (bus.*); external = a WheelDrive handed to the node in process (the mock '
                  'hardware)', '', choices=('can', 'external'), read_only=True),
        *bus_param_specs(),
    ]


class CanDriver(Node):
    """The wheel drives' topic side; see the module docstring."""

    def __init__(self, drive: WheelDrive | None = None, *, node_name: str = 'can_driver',
                 bus: can.BusABC | None = None, clock: Callable[[], float] | None = None, **kwargs: Any) -> None:
        """Declare the parameters (descriptors, validation), open the device side, subscribe, start the timer.

        ``drive``: an external WheelDrive; ``bus``: a python-can bus to use with ``source: can``
        instead of opening one from ``bus.*`` (it stays the caller's; tests hand in a virtual
        bus); ``clock`` [s]: time base of the CAN receive stamps, timeouts and back-offs
        (default: the node's clock). ``kwargs`` go to rclpy's Node (context=, parameter_overrides=, ...).
        Raises ParameterError for bad parameters.
        """
        super().__init__(node_name, **kwargs)
        #: Serialises the timer, the command callback and the CAN wake-ups (MultiThreadedExecutor).
        self._cb_lock = threading.RLock()
        self._specs = _specs(external=drive is not None)
        self._p = declare_parameters(self, self._specs)
        install_validator(self, self._specs, on_change=self._p.update)
        self._diag = Diagnostics(self, hardware_id='wheel_drives')
        self._can_drive: CanWheelDrive | None = None
        self._can: CanAttachment | None = None
        if self._p['source'] == 'can':
            if drive is not None:
                msg = 'parameter source is can but a WheelDrive object was handed to the node (use external)'
                raise ParameterError(msg)
            drive = self._can_drive = CanWheelDrive(can_settings(self._p, DRIVES), bus=bus,
                                                    clock=clock or (lambda: now_sec(self)))
        self._drive = drive
        self._pub = self.create_publisher(JointState, topics.WHEEL_STATES, topics.CONTROL_QOS)
        self._sub = self.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, self._on_command,
                                             topics.CONTROL_QOS)
        self._start = now_sec(self)
        self._last_cmd: float | None = None
        self._timed_out = True
        self._ticks = 0
        self._last_hold = -math.inf
        self._safe: str | None = None
        self._last_stamp = -math.inf
        self._deferred: WheelSample | None = None
        #: Counters: commands applied / refused, feedback published / refused, safe-state hold commands sent.
        self.counts = {'commands': 0, 'refused_commands': 0, 'published': 0, 'refused_feedback': 0, 'holds': 0,
                       'deferred': 0}
        self._gate = SampleGate(self._diag, self.counts, key='drive', silent='drives silent',
                                refused='feedback refused', counter='refused_feedback', ok='feedback arriving')
        if drive is None:
            self._diag.set('drive', ERROR, 'no drive: no data source configured')
        self._diag.set('command', WARN, 'no command yet: zero torque, holding brake')
        self._timer = self.create_timer(1.0 / self._p['rate'], self._on_timer)
        if self._can_drive is not None:
            self._can = CanAttachment(self, self._diag, self._can_drive.link, self._on_data,
                                      self._cb_lock, publish_from=self._p['bus.publish_from'])
            self._hold(now_sec(self), 'no command yet')
        elif drive is not None:
            drive.command(0.0, 0.0, True)

    def destroy_node(self) -> None:
        """Stop the CAN side (Notifier, the bus if the node opened it), then destroy the node."""
        if self._can is not None:
            self._can.close()  # no more wake-ups (a late frame's does nothing), then the link stops
        elif self._can_drive is not None:
            self._can_drive.close()
        super().destroy_node()

    # -- safe state (CAN) ------------------------------------------------------------------------
    def _can_fault(self) -> str | None:
        """Why the bus side is not fit to pass torques on (bus not open, an ERROR condition), or None."""
        return None if self._can is None else self._can.error_reason()

    def _hold(self, now: float, reason: str) -> None:
        """Safe state on the bus: zero torque and the holding brake, at most once per command cycle.

        Repeated at the DBC command cycle (from the timer and in place of the controller's
        commands) so that the drives see a commanded brake rather than a silent bus.
        """
        assert self._can_drive is not None
        if self._safe != reason:
            self._safe = reason
            self._diag.set('safe_state', ERROR, f'{reason}: zero torque and holding brake')
        gate = self._can_drive.cycle - 0.5 / self._p['rate']
        if now - self._last_hold >= gate or now < self._last_hold:
            self._last_hold = now
            self.counts['holds'] += 1
            self._can_drive.command(0.0, 0.0, True)

    def _release(self) -> None:
        if self._safe is not None:
            self._safe = None
            self._diag.set('safe_state', OK, 'released: torques passed on')

    @property
    def safe_state(self) -> str | None:
        """Why the CAN drives are held in the safe state (zero torque, holding brake), or None."""
        return self._safe

    # -- commands --------------------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        with self._cb_lock:
            self._command_in(msg)

    def _command_in(self, msg: JointState) -> None:
        now = now_sec(self)
        req = parse_torque_command(msg)
        reason = req if isinstance(req, str) else check_fresh('torque command', msg.header.stamp, now,
                                                              self._p['command_timeout'])
        if reason is not None or isinstance(req, str):
            self.counts['refused_commands'] += 1
            self._diag.set('command', WARN, f'refused: {reason}', {'refused': self.counts['refused_commands']})
            return
        limit = self._p['torque_limit']
        self._last_cmd = now
        self._timed_out = False
        self.counts['commands'] += 1
        self._diag.set('command', OK, 'commands arriving')
        if self._can_drive is not None:
            fault = self._can_fault()
            if fault is not None:
                self._hold(now, fault)
                return
            self._release()
        if self._drive is not None:
            self._drive.command(clip(req.tau_r, limit), clip(req.tau_l, limit), req.hold)

    # -- feedback --------------------------------------------------------------------------------
    def _on_timer(self) -> None:
        with self._cb_lock:
            self._timer_tick()

    def _timer_tick(self) -> None:
        now = now_sec(self)
        self._ticks += 1
        if self._ticks % max(1, round(self._p['rate'])) == 0:
            self._diag.publish()  # once a second
        if self._start <= 0.0:
            self._start = now  # simulated time had not started at construction
        if self._can is not None:
            self._can.service()
        self._watchdog(now)
        if self._can_drive is not None:
            fault = self._can_fault() or ('no valid command' if self._timed_out else None)
            if fault is not None:
                self._hold(now, fault)
        if self._drive is None:
            return
        if self._deferred is not None and now > self._last_stamp:
            sample, self._deferred = self._deferred, None
            self._publish_deferred(sample, now)
        self._read(now, from_timer=True)

    def _publish_deferred(self, sample: WheelSample, now: float) -> None:
        self._last_stamp = now
        self._pub.publish(joint_state_message(sample, to_time_msg(now)))
        self.counts['published'] += 1
        self.counts['deferred'] += 1
        self._gate.passed(now, report=False)

    def _on_data(self) -> None:
        """A feedback pair arrived on the bus: publish it now (frame rate, low latency)."""
        if self._drive is not None:
            self._read(now_sec(self), from_timer=False)

    def _read(self, now: float, from_timer: bool) -> None:
        assert self._drive is not None
        got = self._gate.take(self._drive.read, self._check, now, from_timer=from_timer, start=self._start,
                              timeout=self._p['feedback_timeout'])
        if got is None:
            return
        sample, stamp = got
        if self._can_drive is not None and stamp <= self._last_stamp:
            # on sim time the node clock follows /clock a message late: a new feedback pair can carry
            # the previous pair's receive time; hold it until the clock has moved on, then stamp it now
            self._deferred = sample
            return
        self._deferred = None
        self._last_stamp = stamp
        self._pub.publish(joint_state_message(sample, to_time_msg(stamp)))
        self.counts['published'] += 1
        self._gate.passed(now)

    def _watchdog(self, now: float) -> None:
        since = self._last_cmd if self._last_cmd is not None else self._start
        if not self._timed_out and now - since > self._p['command_timeout']:
            self._timed_out = True
            if self._can_drive is not None:
                self._hold(now, 'no valid command')
            elif self._drive is not None:
                self._drive.command(0.0, 0.0, True)
            self._diag.set('command', ERROR,
                           f'no valid command for {self._p["command_timeout"]:.3f} s: zero torque, holding brake')

    def _check(self, sample: WheelSample) -> str | None:
        values: Sequence[float] = (*sample.position, *sample.velocity, *sample.effort)
        if len(sample.position) != 2 or len(sample.velocity) != 2 or len(sample.effort) != 2:
            return 'feedback must have 2 positions, velocities and efforts'
        if not all(math.isfinite(v) for v in values):
            return f'value not finite: {values}'
        limit = self._p['max_wheel_speed']
        for wheel, w in zip(topics.WHEEL_NAMES, sample.velocity):
            if abs(w) > limit:
                return f'{wheel} speed {w:.4g} rad/s beyond {limit:.4g} rad/s'
        return None

    @property
    def timed_out(self) -> bool:
        """Whether the command watchdog has tripped (zero torque, holding brake)."""
        return self._timed_out

    @property
    def can_drive(self) -> CanWheelDrive | None:
        """The CAN drives (``source: can``), else None."""
        return self._can_drive


def main(args: list[str] | None = None) -> int:
    """Console entry point: ``ros2 run walkassist_ros can_driver``."""
    return run_node(CanDriver, args)
