"""wheel_drives: the wheel drives at topic level: torque commands in, wheel states out, every torque governed.

Topic side: subscribes ``wheel_torque_cmd`` (sensor_msgs/JointState, effort N m per wheel by
name; a 2-entry ``position`` asks for the holding brake) and ``imu`` (the forward specific force
``linear_acceleration.x`` [m/s^2] feeds the governor's slope envelope). Publishes
``wheel_states`` (position rad, velocity rad/s, effort N m the drive applies) from the drives'
feedback, checked (finite, speed within ``max_wheel_speed`` [rad/s]), and reports on /diagnostics.

Contract:

- Every torque, each cyclic repeat and each safe-state frame passes the safety governor
  (:mod:`walkassist_ros.control.safety`; ``governor.*``, ``mode``, ``robot.*``, ``torque_limit``
  [N m]) with the freshest measured wheel speeds and slope.
- The latest command is held and repeated every DBC command cycle (10 ms, + 2 %); a non-finite
  effort gives zero torque and the holding brake at once. No valid command for
  ``command_timeout`` [s] (0.05): zero torque and the holding brake; ``command_timeout`` stays
  at least two command cycles below ``drive_watchdog`` [s] (0.1, the drives' own watchdog).
- While any ERROR condition of the CAN layer is active the node is in the safe state
  (``wheel_drives: safe_state`` ERROR): zero torque with the holding brake, at once and then once
  per command cycle.

Device side (parameter ``source``): ``can`` (default without a drive object): the two drives on
the bus (:class:`~walkassist_ros.nodes.can_sources.CanWheelDrive`, ``bus.*``), or with
``drives.protocol: cia402`` CANopen CiA 402 drives
(:class:`~walkassist_ros.nodes.cia402_drive.Cia402WheelDrive`, ``drives.*``); ``external``: a
:class:`~walkassist_ros.nodes.sources.WheelDrive` handed in (the mock's in-process drives).

Timing, supervision, the safe state and the fault table: docs/can.md, "wheel_drives: the torque
path" and "CiA 402 drives"; parameters: docs/nodes.md, "wheel_drives".
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can
from geometry_msgs.msg import InertiaStamped
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.can.protocol import DRIVES, Protocol, default_dbc
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.safety import SafetyGovernor
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.bus_attachment import CanAttachment, close_device_side
from walkassist_ros.nodes.bus_link import DriveBackend
from walkassist_ros.nodes.bus_params import bus_param_specs, can_settings
from walkassist_ros.nodes.can_sources import CanWheelDrive, command_cycle
from walkassist_ros.nodes.checks import check_fresh, now_sec, to_sec, to_time_msg
from walkassist_ros.nodes.cia402_drive import Cia402WheelDrive, cia402_config, drives_param_specs
from walkassist_ros.nodes.diagnostics import ERROR, OK, WARN, Diagnostics
from walkassist_ros.nodes.governor import GOVERNOR_ROBOT_SPECS, GOVERNOR_SPECS, GovernorReport, governor_from_values
from walkassist_ros.nodes.params import ParamSpec, declare_parameters, install_validator
from walkassist_ros.nodes.sensor_node import SampleGate
from walkassist_ros.nodes.sources import WheelDrive
from walkassist_ros.nodes.spin import run_node
from walkassist_ros.nodes.wheel_messages import TorqueRequest, joint_state_message, parse_torque_command
from walkassist_ros.sim.devices import WheelSample

__all__ = ['DEPRECATION', 'OLD_NAME', 'REPEAT_GUARD', 'WheelDrives', 'deprecated_main', 'main', 'timing_check']

#: A held command is repeated once the last frame is this fraction of a command cycle older than the cycle
#: (10.2 ms for the DBC's 10 ms): on simulated time in lock-step the clock stands still exactly one cycle after
#: the last command while the mock awaits the controller's answer, and a repeat then would race that answer.
REPEAT_GUARD = 0.02


def _specs(external: bool = False) -> list[ParamSpec]:
    """The node's parameters; ``source`` defaults to external when a drive object is handed in, else can."""
    return [
        ParamSpec('rate', 200.0, 'rate at which drive feedback is read and wheel_states published', 'Hz',
                  1.0, 5000.0, read_only=True),
        ParamSpec('command_timeout', 0.05, 'no valid command for this long: zero torque and holding brake; must '
                  'stay at least two command cycles below drive_watchdog', 's', 0.001, 10.0),
        ParamSpec('drive_watchdog', 0.1, "the drives' own command watchdog, a property of the drives (not set by "
                  'this node): a drive that gets no valid command frame for this long gives zero torque and its '
                  'holding brake', 's', 0.01, 10.0, read_only=True),
        ParamSpec('torque_limit', 10.0, 'largest torque per wheel sent to a drive', 'N m', 1e-6, 1000.0),
        ParamSpec('max_wheel_speed', 60.0, 'feedback with a larger wheel speed is refused as out of range',
                  'rad/s', 1e-3, 1e4),
        ParamSpec('feedback_timeout', 0.1, 'no valid drive feedback for this long: drives reported silent', 's',
                  0.001, 10.0),
        ParamSpec('source', 'external' if external else 'can', 'where the drives are: can = the DriveR/DriveL '
                  'frames on the bus (bus.*); external = a WheelDrive handed to the node in process (the mock '
                  'hardware)', '', choices=('can', 'external'), read_only=True),
        *bus_param_specs(),
        *drives_param_specs(),
        *GOVERNOR_SPECS,
        *GOVERNOR_ROBOT_SPECS,
    ]


#: Parameters whose change rebuilds the governor's parameters (its measurements and counts stay).
_GOVERNOR_NAMES = frozenset({'torque_limit', *(s.name for s in (*GOVERNOR_SPECS, *GOVERNOR_ROBOT_SPECS))})


def timing_check(values: Mapping[str, Any], cycle: float) -> str | None:
    """Why ``command_timeout`` leaves too little margin below ``drive_watchdog`` (two command cycles [s]), or None."""
    timeout, watchdog = float(values['command_timeout']), float(values['drive_watchdog'])
    if timeout + 2.0 * cycle > watchdog + 1e-12:
        return (f'command_timeout {timeout:.3g} s leaves {1e3 * (watchdog - timeout):.3g} ms below drive_watchdog '
                f"{watchdog:.3g} s (the drives' watchdog); at least two command cycles ({2e3 * cycle:.3g} ms) are "
                'needed, so that hold frames reach the drives before their watchdog trips')
    return None


def _cross_check(cycle: float) -> Callable[[dict[str, Any]], str | None]:
    def check(values: dict[str, Any]) -> str | None:
        reason = timing_check(values, cycle)
        if reason is not None:
            return reason
        try:
            governor_from_values(values, values['torque_limit'])
        except (ParameterError, ValueError) as err:
            return str(err)
        return None
    return check


def _dbc_cycle(values: Mapping[str, Any], required: bool) -> float:
    """The command cycle [s] of the DBC named by ``bus.dbc`` (0.01 s if it cannot be read and is not ``required``)."""
    path = values.get('bus.dbc') or default_dbc()
    try:
        return command_cycle(Protocol.load(path))
    except CanLayerError as err:
        if required:
            msg = f'parameter bus.dbc: {err}'
            raise ParameterError(msg) from err
        return 0.01


def _finite(value: Any) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


class WheelDrives(Node):
    """The wheel drives' topic side; see the module docstring."""

    def __init__(self, drive: WheelDrive | None = None, *, node_name: str = 'wheel_drives',
                 bus: can.BusABC | None = None, clock: Callable[[], float] | None = None, **kwargs: Any) -> None:
        """Declare the parameters (descriptors, validation), open the device side, subscribe, start the timers.

        ``drive``: an external WheelDrive; ``bus``: a python-can bus to use with ``source: can``
        instead of opening one from ``bus.*`` (it stays the caller's; tests hand in a virtual
        bus); ``clock`` [s]: time base of the CAN receive stamps, timeouts and back-offs, of the
        command freshness and watchdog, the cyclic repeats and the governor (default: the node's
        clock). ``kwargs`` go to rclpy's Node (context=, parameter_overrides=, ...).
        Raises ParameterError for bad parameters.
        """
        super().__init__(node_name, **kwargs)
        #: Serialises the timers, the subscriptions and the CAN wake-ups (MultiThreadedExecutor).
        self._cb_lock = threading.RLock()
        self._specs = _specs(external=drive is not None)
        self._p = declare_parameters(self, self._specs)
        can_source = self._p['source'] == 'can'
        cia402 = can_source and self._p['drives.protocol'] == 'cia402'
        self._cycle = float(self._p['drives.sync_period']) if cia402 else \
            _dbc_cycle(self._p, required=can_source)
        check = _cross_check(self._cycle)
        reason = check(dict(self._p))
        if reason is not None:
            msg = f'parameters: {reason}'
            raise ParameterError(msg)
        install_validator(self, self._specs, cross_check=check, on_change=self._on_params)
        self._time: Callable[[], float] = clock or (lambda: now_sec(self))
        self._diag = Diagnostics(self, hardware_id='wheel_drives', period=None)  # _timer_tick: 1 Hz
        self._governor: SafetyGovernor = governor_from_values(self._p, self._p['torque_limit'])
        self._gov_report = GovernorReport(self._diag, self._governor)
        drive = self._open_drive(drive, bus, clock, can_source, cia402)
        self._repeat_period = self._cycle * (1.0 + REPEAT_GUARD)
        self._drive = drive
        self._pub = self.create_publisher(JointState, topics.WHEEL_STATES, topics.CONTROL_QOS)
        self._sub = self.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, self._on_command,
                                             topics.CONTROL_QOS)
        self._imu_sub = self.create_subscription(Imu, topics.IMU, self._on_imu, topics.CONTROL_QOS)
        # the controller's announced load: the governor's envelope is for it (never beyond governor.max_payload)
        self._load_sub = self.create_subscription(InertiaStamped, topics.LOAD, self._on_load, topics.CONTROL_QOS)
        self._start = self._time()
        #: The latest valid command (held and repeated until the next one or the timeout), None before.
        self._cmd: TorqueRequest | None = None
        #: Set by a non-finite command: zero torque and hold until the next valid command.
        self._cmd_fault: str | None = None
        self._last_cmd: float | None = None
        self._timed_out = True
        self._ticks = 0
        self._safe: str | None = None
        #: Driver-clock time [s] of the last frame pair (or external command) handed to the drives.
        self._last_tx = -math.inf
        self._last_stamp = -math.inf
        self._deferred: WheelSample | None = None
        #: Counters: commands applied / refused / non-finite, imu readings taken / refused, feedback published /
        #: refused, frames handed to the drives (in all, cyclic repeats, with the holding brake).
        self.counts = {'commands': 0, 'refused_commands': 0, 'non_finite_commands': 0, 'imu': 0, 'refused_imu': 0,
                       'published': 0, 'refused_feedback': 0, 'deferred': 0, 'frames': 0, 'repeats': 0, 'holds': 0}
        self._gate = SampleGate(self._diag, self.counts, key='drive', silent='drives silent',
                                refused='feedback refused', counter='refused_feedback', ok='feedback arriving')
        if drive is None:
            self._diag.set('drive', ERROR, 'no drive: no data source configured')
        self._diag.set('command', WARN, 'no command yet: zero torque, holding brake')
        self._timer = self.create_timer(1.0 / self._p['rate'], self._on_timer)
        #: The cyclic transmission: re-armed after every frame, fires one repeat period later.
        self._cycle_timer = self.create_timer(self._repeat_period, self._on_cycle)
        if self._can_drive is not None:
            self._can = CanAttachment(self, self._diag, self._can_drive.link, self._on_data,
                                      self._cb_lock, publish_from=self._p['bus.publish_from'])
        with self._cb_lock:
            self._output(self._time())

    def _open_drive(self, drive: WheelDrive | None, bus: can.BusABC | None, clock: Callable[[], float] | None,
                    can_source: bool, cia402: bool) -> WheelDrive | None:
        """The device side: the DBC or CiA 402 drives on the bus (``source: can``), or ``drive`` as handed in."""
        self._can_drive: DriveBackend | None = None
        self._can: CanAttachment | None = None
        if can_source:
            if drive is not None:
                msg = 'parameter source is can but a WheelDrive object was handed to the node (use external)'
                raise ParameterError(msg)
            settings = can_settings(self._p, DRIVES)
            if cia402:
                # a simulated clock does not move with the wall: the SYNC thread polls it
                sim = clock is not None or bool(self.get_parameter('use_sim_time').value)
                config = cia402_config(self._p, rpdo_deadline=self._p['drive_watchdog'],
                                       poll_period=0.001 if sim else None,
                                       backoff_initial=self._p['bus.backoff_initial'],
                                       backoff_max=self._p['bus.backoff_max'])
                self._can_drive = Cia402WheelDrive(settings.bus, config, bus=bus, clock=self._time,
                                                   reopen_period=settings.reopen_period)
            else:
                self._can_drive = CanWheelDrive(settings, bus=bus, clock=self._time)
            self._cycle = self._can_drive.cycle
            return self._can_drive
        return drive

    def destroy_node(self) -> None:
        """Stop the CAN side (Notifier, the bus if the node opened it), then destroy the node."""
        close_device_side(self._can, self._can_drive)
        super().destroy_node()

    def _on_params(self, changed: dict[str, Any]) -> None:
        self._p.update(changed)
        if _GOVERNOR_NAMES & set(changed):
            with self._cb_lock:
                self._governor.params = governor_from_values(self._p, self._p['torque_limit']).params

    # -- what goes to the drives -----------------------------------------------------------------
    def _safe_reason(self) -> str | None:
        """Why the drives get zero torque with the holding brake instead of the held command, or None."""
        if self._can is not None:
            fault = self._can.error_reason()
            if fault is not None:
                return fault
        if self._cmd_fault is not None:
            return self._cmd_fault
        if self._cmd is None:
            return 'no command yet'
        if self._timed_out:
            return 'no valid command'
        return None

    def _set_safe(self, reason: str | None) -> None:
        if reason == self._safe:
            return
        self._safe = reason
        if reason is None:
            self._diag.set('safe_state', OK, 'released: torques passed on')
        else:
            self._diag.set('safe_state', ERROR, f'{reason}: zero torque and holding brake')

    def _output(self, now: float) -> None:
        """Govern what the drives should get now (the held command, or the safe state) and hand it to them."""
        if self._drive is None:
            return
        reason = self._safe_reason()
        self._set_safe(reason)
        cmd = self._cmd
        if reason is not None or cmd is None:
            tau_r, tau_l, hold = 0.0, 0.0, True
        else:
            tau_r, tau_l, hold = cmd.tau_r, cmd.tau_l, cmd.hold
        g = self._governor.govern(now, tau_r, tau_l, hold)
        self._last_tx = now
        self.counts['frames'] += 1
        if g.hold:
            self.counts['holds'] += 1
        self._drive.command(g.tau_r, g.tau_l, g.hold)
        self._cycle_timer.reset()

    def _follow(self, now: float) -> None:
        """Send at once when the safe state begins or ends (a CAN fault raised or cleared)."""
        if self._drive is not None and self._safe_reason() != self._safe:
            self._output(now)

    @property
    def safe_state(self) -> str | None:
        """Why the drives are held in the safe state (zero torque, holding brake), or None."""
        return self._safe

    @property
    def governor(self) -> SafetyGovernor:
        """The safety governor every torque passes."""
        return self._governor

    @property
    def repeat_period(self) -> float:
        """Time [s] after the last frame at which the held command goes out again (the DBC cycle plus the guard)."""
        return self._repeat_period

    # -- commands and imu ------------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        with self._cb_lock:
            self._command_in(msg)

    def _command_in(self, msg: JointState) -> None:
        now = self._time()
        if not all(_finite(e) for e in msg.effort):
            self.counts['non_finite_commands'] += 1
            self._cmd_fault = 'non-finite torque command'
            self._diag.set('command', ERROR, 'non-finite torque command: zero torque and holding brake at once',
                           {'non_finite': self.counts['non_finite_commands']})
            self._output(now)
            return
        req = parse_torque_command(msg)
        reason = req if isinstance(req, str) else check_fresh('torque command', msg.header.stamp, now,
                                                              self._p['command_timeout'])
        if reason is not None or isinstance(req, str):
            self.counts['refused_commands'] += 1
            self._diag.set('command', WARN, f'refused: {reason}', {'refused': self.counts['refused_commands']})
            return
        self._cmd = req
        self._cmd_fault = None
        self._last_cmd = now
        self._timed_out = False
        self.counts['commands'] += 1
        self._diag.set('command', OK, 'commands arriving')
        self._output(now)

    def _on_load(self, msg: InertiaStamped) -> None:
        """The controller's announced load [kg] into the governor (ignored if not finite or out of time order)."""
        with self._cb_lock:
            self._governor.update_mass(to_sec(msg.header.stamp), msg.inertia.m, now=self._time())

    def _on_imu(self, msg: Imu) -> None:
        with self._cb_lock:
            now = self._time()
            fx = msg.linear_acceleration.x
            reason = None if _finite(fx) else 'imu: forward specific force not finite'
            if reason is None:
                reason = check_fresh('imu', msg.header.stamp, now, self._p['governor.slope_max_age'])
            if reason is None and not self._governor.update_slope(to_sec(msg.header.stamp), float(fx)):
                self.counts['refused_imu'] += 1  # not newer than the last reading (a repeat): nothing to learn
                return
            if reason is not None:
                self.counts['refused_imu'] += 1
                self._diag.set('imu', WARN, f'refused: {reason}', {'refused': self.counts['refused_imu']})
                return
            self.counts['imu'] += 1
            self._diag.set('imu', OK, 'slope readings arriving')

    # -- timers ----------------------------------------------------------------------------------
    def _on_cycle(self) -> None:
        """The cyclic transmission: the held command (or the safe state) again, re-governed, once per cycle."""
        with self._cb_lock:
            now = self._time()
            self._watchdog(now)
            if now - self._last_tx >= self._repeat_period - 1e-9 or now < self._last_tx:
                self.counts['repeats'] += 1
                self._output(now)

    def _on_timer(self) -> None:
        with self._cb_lock:
            self._timer_tick()

    def _timer_tick(self) -> None:
        now = self._time()
        self._ticks += 1
        if self._ticks % max(1, round(self._p['rate'])) == 0:
            self._gov_report.report()
            self._diag.publish()  # once a second
        if self._start <= 0.0:
            self._start = now  # simulated time had not started at construction
        if self._can is not None:
            self._can.service()
        self._watchdog(now)
        self._follow(now)
        if self._drive is None:
            return
        if self._deferred is not None and now > self._last_stamp:
            sample, self._deferred = self._deferred, None
            self._publish_deferred(sample, now)
        self._read(now, from_timer=True)

    def _watchdog(self, now: float) -> None:
        since = self._last_cmd if self._last_cmd is not None else self._start
        if not self._timed_out and now - since > self._p['command_timeout']:
            self._timed_out = True
            self._diag.set('command', ERROR,
                           f'no valid command for {self._p["command_timeout"]:.3f} s: zero torque, holding brake')
            self._output(now)

    # -- feedback --------------------------------------------------------------------------------
    def _publish_deferred(self, sample: WheelSample, now: float) -> None:
        self._last_stamp = now
        self._pub.publish(joint_state_message(sample, to_time_msg(now)))
        self.counts['published'] += 1
        self.counts['deferred'] += 1
        self._gate.passed(now, report=False)

    def _on_data(self) -> None:
        """A feedback pair arrived on the bus: publish it now (frame rate, low latency); follow a new fault."""
        if self._drive is not None:
            now = self._time()
            self._read(now, from_timer=False)
            self._follow(now)

    def _read(self, now: float, from_timer: bool) -> None:
        assert self._drive is not None
        got = self._gate.take(self._drive.read, self._check, now, from_timer=from_timer, start=self._start,
                              timeout=self._p['feedback_timeout'])
        if got is None:
            return
        sample, stamp = got
        self._governor.update_speeds(stamp, sample.velocity[0], sample.velocity[1])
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
    def can_drive(self) -> DriveBackend | None:
        """The CAN drives (``source: can``: CanWheelDrive, or Cia402WheelDrive with ``drives.protocol: cia402``)."""
        return self._can_drive


def main(args: list[str] | None = None) -> int:
    """Console entry point: ``ros2 run walkassist_ros wheel_drives``."""
    return run_node(WheelDrives, args)


#: The node's name before it was renamed wheel_drives (release 0.1); the deprecated alias runs under it.
OLD_NAME = 'can_driver'
DEPRECATION = (f'the executable {OLD_NAME} is deprecated and goes away in the next release: use '
               f'`ros2 run walkassist_ros wheel_drives` (node name wheel_drives; parameter files with a '
               f'{OLD_NAME}: section need it renamed). This run is the node under its old name {OLD_NAME}.')


class _OldNamedWheelDrives(WheelDrives):
    """WheelDrives under its old node name, so that existing parameter files and remaps still apply."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault('node_name', OLD_NAME)
        super().__init__(*args, **kwargs)
        self.get_logger().warning(DEPRECATION)


_OldNamedWheelDrives.__name__ = 'CanDriver'


def deprecated_main(args: list[str] | None = None) -> int:
    """The old executable ``ros2 run walkassist_ros can_driver``: a deprecation warning, then the node as before."""
    import sys
    import warnings

    warnings.warn(DEPRECATION, DeprecationWarning, stacklevel=1)
    print(f'{OLD_NAME}: warning: {DEPRECATION}', file=sys.stderr, flush=True)
    return run_node(_OldNamedWheelDrives, args)
