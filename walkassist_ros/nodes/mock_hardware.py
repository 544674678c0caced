"""mock_hardware: the simulated walker of ``walkassist_ros.sim`` standing in for the drives and sensors.

The walker is :class:`walkassist_ros.sim.plant.Plant` (eq. 12) with the user force
:class:`~walkassist_ros.sim.user.UserForce` [N], read through the sensor models of
:mod:`walkassist_ros.sim.sensors` and the fault models of :mod:`walkassist_ros.sim.faults`.
:class:`SimulatedWalker` ties them together without rclpy; :class:`MockHardware` is the node.

Each tick (``rate`` Hz, >= 200) the mock samples the walker at t_k [s], emits the samples
(through the faults) and integrates the plant to t_k + 1/rate with the last commanded torques
[N m], held over the tick. Commands are checked as wheel_drives checks them
(:func:`~walkassist_ros.nodes.wheel_messages.parse_torque_command`). With interface ``topics`` every
command passes a :class:`~walkassist_ros.control.safety.SafetyGovernor` fed with the readings the
mock emits, never the true state; with ``devices``, ``bus`` or ``cia402`` wheel_drives governs.
The drive's watchdog (no valid command for ``command_timeout`` s) gives zero torque and the
holding brake, tau = -``brake_gain`` w [N m].

Time: with ``use_sim_clock`` the mock owns time (/clock, optionally lock-step); sim time [s] =
``start_time`` + walk time. Without it the stamps follow the node clock and each tick integrates
the real time elapsed.

Interfaces, lock-step, the drive model, the faults and every parameter: docs/nodes.md,
"Mock hardware" and "What mpc_controller and session/graph.py rely on in mock_hardware".
Beside the node: its parameters (:mod:`.mock_params`) and its bus side (:mod:`.mock_bus`).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can
from geometry_msgs.msg import InertiaStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from walkassist_ros.bag.decode import message_decoder
from walkassist_ros.bag.errors import ReaderError
from walkassist_ros.can.cia402_emulator import Cia402Emulator
from walkassist_ros.can.emulator import EmulatorFaults, WalkerEmulator
from walkassist_ros.control.safety import SafetyGovernor
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import check_fresh, now_sec, time_parts, to_sec, yaw_quaternion
from walkassist_ros.nodes.diagnostics import ERROR, OK, WARN, Diagnostics
from walkassist_ros.nodes.governor import GOVERNOR_SPECS, GovernorReport, governor_from_values
from walkassist_ros.nodes.mock_bus import MockBus
from walkassist_ros.nodes.mock_params import (
    INTERFACES,
    build_faults,
    build_user,
    build_walker,
    mock_cross_check,
    mock_param_specs,
)
from walkassist_ros.nodes.mock_topics import MockTopics
from walkassist_ros.nodes.params import (
    config_from_values,
    config_param_specs,
    declare_parameters,
    install_validator,
    parameter_values,
)
from walkassist_ros.nodes.spin import run_node
from walkassist_ros.nodes.wheel_messages import parse_torque_command
from walkassist_ros.sim.bus_faults import CAN_FAULTS
from walkassist_ros.sim.devices import STREAMS, Slot, SlotDrive
from walkassist_ros.sim.plant import PlantState

__all__ = ['CAN_FAULTS', 'CLOCK_QOS', 'INTERFACES', 'MockHardware', 'main', 'mock_param_specs']

#: /clock: reliable, keep last 1, volatile; matches rclpy's best-effort clock subscription too.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: ground_truth goes out on every n-th tick (the controller's odom rate at 200 Hz samples: 40 Hz).
_TRUTH_EVERY = 5
#: Wall time [s] the lock-step peers must stay matched before the first sample.
_SETTLE = 0.05
#: Period [s, wall] of the lock-step timer: start and timeouts only (the answering command ticks
#: the mock at once), so that it adds few executor wake-ups per tick.
_LOCK_STEP_POLL = 0.01


class MockHardware(Node):
    """The simulated walker as a node; see the module docstring."""

    def __init__(self, node_name: str = 'mock_hardware', *, bus: can.BusABC | None = None, **kwargs: Any) -> None:
        """Declare and check the parameters, build the walker, create the interface; kwargs go to rclpy's Node.

        ``bus``: with ``interface: bus``, a python-can bus to answer on instead of opening one
        from ``bus.*`` (it stays the caller's). Raises ParameterError (naming the parameter)
        for a bad parameter file, or when the bus cannot be opened.
        """
        super().__init__(node_name, **kwargs)
        self._specs = mock_param_specs() + [dataclasses.replace(s, read_only=True)
                                            for s in (*config_param_specs(), *GOVERNOR_SPECS)]
        values = declare_parameters(self, self._specs)
        self._p = values
        self._sim_clock = bool(values['use_sim_clock'])
        # sim time starts at start_time; without the sim clock at the node clock's now (if it has one)
        start = values['start_time']
        if not self._sim_clock and now_sec(self) > 0.0:
            start = now_sec(self)
        #: The safety governor in front of the simulated drives (interface topics only; else None: the
        #: driver node governs).
        self.governor: SafetyGovernor | None = None
        if values['interface'] == 'topics':
            self.governor = governor_from_values(values, config_from_values(values).guidance.torque_limit)
        self.walker = build_walker(values, start, self.governor)
        #: The plant (true state, user's work integral), for the graph runner and tests.
        self.plant = self.walker.plant
        install_validator(self, self._specs, cross_check=mock_cross_check, on_change=self._on_params)
        self._lock = threading.RLock()
        self._devices = values['interface'] == 'devices'
        self._bus_mode = values['interface'] in ('bus', 'cia402')
        self._lock_step = self._sim_clock and bool(values['lock_step']) and not self._devices
        self._real_time = bool(values['real_time']) or not self._sim_clock
        self._diag = Diagnostics(self, hardware_id='mock_hardware')
        self._governor_report = GovernorReport(self._diag, self.governor) if self.governor is not None else None
        self._gov_clipped = 0
        self._clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, CLOCK_QOS) if self._sim_clock else None
        self._clock_msg = ClockMsg()  # filled in place (_publish_clock)
        self._truth_pub = (self.create_publisher(Odometry, topics.GROUND_TRUTH, topics.CONTROL_QOS)
                           if values['ground_truth'] else None)
        self._truth_msg = Odometry()
        self._truth_msg.header.frame_id = topics.FRAME_ODOM
        self._truth_msg.child_frame_id = topics.FRAME_BASE
        self._init_interface(values, bus)
        self._started = False
        self._enabled = bool(values['autostart'])
        self._awaiting: tuple[int, int] | None = None
        self._await_since = 0.0
        self._next_due = 0.0
        self._last_clock_kick = 0.0
        self._ready_since: float | None = None
        #: Called after each emission of samples (each tick), in the callback that ticked, or None
        #: (the graph runner's stop check).
        self.on_emit: Callable[[], None] | None = None
        #: Counters for tests and diagnostics.
        self.counts = {'ticks': 0, 'commands': 0, 'refused_commands': 0, 'lock_step_timeouts': 0, 'clock_jumps': 0}
        self._diag.set('command', WARN, 'no command yet: zero torque, holding brake')
        self._diag.set('faults', OK, 'none active')
        if self._governor_report is not None:
            self._governor_report.report()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        period = self.walker.dt if self._real_time else (_LOCK_STEP_POLL if self._lock_step else 0.0)
        if self._bus_mode and self._lock_step:
            period = self.walker.dt  # paces the ticks at wall-clock speed while no answer is awaited
        self._timer = self.create_timer(period, self._on_timer, clock=steady)

    def _init_interface(self, values: Mapping[str, Any], bus: can.BusABC | None) -> None:
        """The interface the mock answers on: in-process devices, the CAN bus, or the topics."""
        self._topics: MockTopics | None = None
        self._slots: dict[str, Slot] = {}
        self._cmd_sub = None
        #: The bus faults to inject (interface ``bus``), merged each tick with the ``faults.can.*``
        #: parameters and the stream faults.
        self.bus_faults = EmulatorFaults()
        #: The bus side (interface ``bus`` or ``cia402``, nodes/mock_bus.py), else None.
        self._can: MockBus | None = None
        self._tick_lock = threading.RLock()
        if self._devices:
            dev_lock = threading.Lock()
            self._slots = {topic: Slot(dev_lock) for topic in STREAMS}
        elif self._bus_mode:
            self._can = MockBus(self, lambda: self._p, bus, self.walker, self.bus_faults, self._on_bus_answer,
                                lock_step=self._lock_step, real_time=self._real_time)
        else:
            self._topics = MockTopics(self, max(values['sensors.accel_noise'] ** 2, 1e-6),
                                      max(values['sensors.gyro_noise'] ** 2, 1e-6))
            # as CDR, decoded by the bag's generated decoder (rclpy's builds it through the Python setters)
            self._decode_command = message_decoder(JointState)
            self._cmd_sub = self.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, self._on_command_data,
                                                     topics.CONTROL_QOS, raw=True)
            # the controller's announced load: the governor's envelope is for it (never beyond its payload)
            self._load_sub = self.create_subscription(InertiaStamped, topics.LOAD, self._on_load, topics.CONTROL_QOS)

    @property
    def emulator(self) -> WalkerEmulator | None:
        """The emulated DBC devices on the bus (interface ``bus``, and the sensors with ``cia402``), else None."""
        return self._can.emulator if self._can is not None else None

    @property
    def drives402(self) -> Cia402Emulator | None:
        """The emulated CiA 402 drives (interface ``cia402``), else None."""
        return self._can.drives402 if self._can is not None else None

    # -- bus interface: the exchange (the devices in nodes/mock_bus.py) --------------------------
    def _on_bus_answer(self) -> None:
        """Both drives answered the feedback (executor thread): integrate on at once, until the next exchange."""
        with self._tick_lock:
            self._answer_in()

    def _answer_in(self) -> None:
        assert self._can is not None
        if not self._can.take_answer():
            return
        if self._diag.level('lock_step') == WARN:
            self._diag.set('lock_step', OK, 'commands answer the feedback again')
        self._run_to_exchange()

    def _run_to_exchange(self) -> None:
        """Tick until a tick puts frames on the bus (the next feedback exchange; at most a DBC cycle)."""
        assert self._can is not None
        for _ in range(1000):
            sent = self._tick()
            if self._can.waiting or sent > 0:
                break
        self._next_due = time.monotonic() + self.walker.dt

    def destroy_node(self) -> None:
        """Stop the emulator (and shut the bus down if the mock opened it), then destroy the node."""
        if self._can is not None:
            self._can.close()
        super().destroy_node()

    # -- public ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Start ticking (with parameter ``autostart: false``; a no-op otherwise)."""
        self._enabled = True

    def true_state(self) -> PlantState:
        """A copy of the plant's true state (pose, speeds, user_work and gravity_work integrals [J])."""
        with self._lock:
            return self.plant.state.copy()

    @property
    def walk_time(self) -> float:
        """Walk time [s] of the current samples."""
        return self.walker.t

    @property
    def sim_time(self) -> float:
        """Stamp [s] of the current samples (sim time with use_sim_clock)."""
        return self.walker.stamp

    @property
    def history(self) -> list[tuple[float, ...]] | None:
        """Rows of HISTORY_COLUMNS per tick (parameter ``history``), else None."""
        return self.walker.history

    def force_source(self) -> Slot:
        """The handle force sensor as a ForceSource (interface ``devices``)."""
        return self._device(topics.USER_FORCE)

    def imu_source(self) -> Slot:
        """The slope sensor as an ImuSource (interface ``devices``)."""
        return self._device(topics.IMU)

    def wheel_drive(self) -> SlotDrive:
        """The wheel drives as a WheelDrive (interface ``devices``)."""
        return SlotDrive(self._device(topics.WHEEL_STATES), self._apply_command)

    def _device(self, topic: str) -> Slot:
        if not self._devices:
            msg = 'the mock serves devices only with parameter interface: devices'
            raise RuntimeError(msg)
        return self._slots[topic]

    # -- parameters -----------------------------------------------------------------------------
    def _on_params(self, changed: dict[str, Any]) -> None:
        values = parameter_values(self, [s.name for s in self._specs])
        self._p = values
        if changed.get('autostart') is True:
            self.start()
        with self._lock:
            if any(name.startswith('user.') for name in changed):
                self.walker.user = build_user(values)
            if any(name.startswith('faults.') for name in changed):
                self.walker.faults, stuck = build_faults(values)
                self.walker.stuck = stuck  # type: ignore[assignment]
            if 'command_timeout' in changed:
                self.walker.command_timeout = float(values['command_timeout'])
                if self._can is not None:
                    self._can.set_watchdog(float(values['command_timeout']))

    # -- commands -------------------------------------------------------------------------------
    def _apply_command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        with self._lock:
            self.walker.command(tau_r, tau_l, hold)
            self.counts['commands'] += 1

    def _on_load(self, msg: InertiaStamped) -> None:
        """The controller's announced load [kg] into the governor (ignored if not finite or out of time order)."""
        if self.governor is not None:
            with self._lock:
                self.governor.update_mass(to_sec(msg.header.stamp), msg.inertia.m, now=self.walker.stamp)

    def _on_command_data(self, data: bytes) -> None:
        """A wheel_torque_cmd as CDR: decoded (the same JointState as rclpy's), then :meth:`_on_command`."""
        try:
            msg = self._decode_command(data)
        except ReaderError as err:
            self.counts['refused_commands'] += 1
            self._diag.set('command', WARN, f'refused: {err}', {'refused': self.counts['refused_commands']})
            return
        self._on_command(msg)

    def _on_command(self, msg: JointState) -> None:
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        req = parse_torque_command(msg)
        reason = req if isinstance(req, str) else check_fresh('torque command', msg.header.stamp,
                                                              self.walker.stamp, self.walker.command_timeout)
        if reason is None and not isinstance(req, str):
            self._apply_command(req.tau_r, req.tau_l, req.hold)
            self._diag.set('command', OK, 'commands arriving')
        else:
            self.counts['refused_commands'] += 1
            self._diag.set('command', WARN, f'refused: {reason}', {'refused': self.counts['refused_commands']})
        if self._awaiting is not None and stamp == self._awaiting:
            self._awaiting = None
            if self._diag.level('lock_step') == WARN:
                self._diag.set('lock_step', OK, 'commands answer the wheel states again')
            if not self._real_time:
                self._tick()

    # -- ticking --------------------------------------------------------------------------------
    def _peers_ready(self) -> bool:
        """Lock-step start: wheel_states and wheel_torque_cmd matched, every sensor and /clock reader matched."""
        out = self._topics
        if out is None or out.wheel_pub.get_subscription_count() < 1:
            return False
        if self._cmd_sub is None or self._cmd_sub.get_publisher_count() < 1:
            return False
        readers = [(out.force_pub, topics.USER_FORCE), (out.imu_pub, topics.IMU),
                   (out.wheel_pub, topics.WHEEL_STATES)]
        if self._clock_pub is not None:
            readers.append((self._clock_pub, topics.CLOCK))
        return all(pub.get_subscription_count() >= self.count_subscribers(name) for pub, name in readers)

    def _on_timer(self) -> None:
        wall = time.monotonic()
        if not self._enabled:
            return
        if not self._started:
            if self._lock_step and not self._bus_mode:
                # the peers matched, and for a settling time (discovery of further readers), before t_0
                ready = self._peers_ready()
                if not ready:
                    self._ready_since = None
                elif self._ready_since is None:
                    self._ready_since = wall
                if self._ready_since is None or wall - self._ready_since < _SETTLE:
                    if self._clock_pub is not None and wall - self._last_clock_kick > 0.01:
                        self._last_clock_kick = wall
                        self._publish_clock(time_parts(self.walker.stamp))
                    return
            if not self._sim_clock:
                now = now_sec(self)
                if now <= 0.0:
                    return  # the node clock has no time yet
                with self._lock:
                    self.walker.rebase(now)  # walk time 0 is now
            self._started = True
            self._next_due = wall
            self._emit()
            return
        if not self._sim_clock:
            self._on_timer_wall()
            return
        if self._bus_mode and self._lock_step and not self._real_time:
            with self._tick_lock:
                self._on_timer_bus(wall)
            return
        if self._awaiting is not None:
            if wall - self._await_since < self._p['lock_step_timeout']:
                return
            self.counts['lock_step_timeouts'] += 1
            self._diag.set('lock_step', WARN, f'no command answered the wheel state within '
                           f'{self._p["lock_step_timeout"]:.3g} s: went on with the last command',
                           {'timeouts': self.counts['lock_step_timeouts']})
            self._awaiting = None
        if self._real_time:
            if wall < self._next_due:
                return
            self._next_due = max(self._next_due + self.walker.dt, wall - 0.1)
        self._tick()

    def _on_timer_wall(self) -> None:
        """Wall clock: integrate the real time elapsed since the last samples, stamp with the node clock's now."""
        now = now_sec(self)
        gap = now - self.walker.stamp
        jump = self._p['max_clock_jump']
        if -jump <= gap < 0.5 * self.walker.dt:
            return  # early (timer jitter), or a small step back of the clock: wait for it
        if gap > jump or gap < -jump:
            with self._lock:
                self.walker.rebase(now)
            self.counts['clock_jumps'] += 1
            self._diag.set('clock', WARN, 'the node clock jumped: sim time re-based onto it, the jump not '
                           'integrated', {'jumps': self.counts['clock_jumps'], 'jump': gap})
            self._emit()
            return
        self._tick(now)

    def _on_timer_bus(self, wall: float) -> None:
        """Bus lock-step: time out a missing answer; without an awaited answer, tick at wall-clock pace."""
        assert self._can is not None
        waiting, answered = self._can.exchange()
        if waiting:
            if answered or wall - self._can.await_since < self._p['lock_step_timeout']:
                return
            self.counts['lock_step_timeouts'] += 1
            self._diag.set('lock_step', WARN, f'no command answered the feedback within '
                           f'{self._p["lock_step_timeout"]:.3g} s: went on with the last command',
                           {'timeouts': self.counts['lock_step_timeouts']})
            self._can.stop_waiting()
            self._next_due = wall
        if wall < self._next_due:
            return
        self._next_due = max(self._next_due + self.walker.dt, wall - 0.1)
        self._tick()

    def _tick(self, stamp: float | None = None) -> int:
        """Advance one tick (to sim time ``stamp`` [s] if given) and emit the new samples.

        Returns the number of frames sent (bus interface).
        """
        with self._lock:
            if self._can is not None:
                self._can.before_tick(self.walker.stamp + self.walker.dt if stamp is None else stamp)
            if stamp is None:
                self.walker.advance()
            else:
                self.walker.advance_to(stamp)
        return self._emit()

    def _emit(self) -> int:
        """Publish /clock and the samples of the current time; in lock-step, await the answering command."""
        with self._lock:
            samples = self.walker.samples()
            walker = self.walker
            self.counts['ticks'] = walker.ticks
            tripped = walker.watchdog_tripped()
            active = walker.active_faults()
            state = walker.plant.state
        parts = time_parts(walker.stamp)
        if self._clock_pub is not None:
            self._publish_clock(parts)
        if self._truth_pub is not None and walker.ticks % _TRUTH_EVERY == 0:
            self._publish_truth(parts, state)
        if self._can is not None:
            sent = self._can.emit(samples, walker.stamp)
            a = self._can.applied()
            fault = self._can.fault_now()
            if fault is not None:
                active = [*active, f'can_{fault[0]}({",".join(fault[1])})']
            n = self._can.commands
            if n != self.counts['commands']:
                self.counts['commands'] = n
                self._diag.set('command', OK, 'commands arriving')
            self._report(a.watchdog_r or a.watchdog_l, active, state)
            if self.on_emit is not None:
                self.on_emit()
            return sent
        awaited: tuple[int, int] | None = None
        if self._devices:
            for topic, sample in samples:
                self._slots[topic].put(sample)
        elif self._topics is not None:
            awaited = self._topics.publish(samples, parts)
        if self._lock_step and awaited is not None:
            self._awaiting = awaited
            self._await_since = time.monotonic()
        self._report(tripped, active, state)
        if self.on_emit is not None:
            self.on_emit()
        return 0

    def _publish_clock(self, parts: tuple[int, int]) -> None:
        """/clock = ``parts`` (sec, nanosec) (the message reused)."""
        c = self._clock_msg.clock
        c.sec, c.nanosec = parts
        self._clock_pub.publish(self._clock_msg)  # type: ignore[union-attr]

    def _publish_truth(self, parts: tuple[int, int], state: PlantState) -> None:
        """The true pose [m, rad] and speeds [m/s, rad/s] on ground_truth, stamped ``parts`` (the message reused)."""
        msg = self._truth_msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = parts
        pose, twist = msg.pose.pose, msg.twist.twist
        pose.position.x, pose.position.y, pose.position.z = state.x, state.y, state.z
        q = pose.orientation
        q.x, q.y, q.z, q.w = yaw_quaternion(state.theta)
        twist.linear.x, twist.angular.z = state.v, state.omega
        self._truth_pub.publish(msg)  # type: ignore[union-attr]

    def _report(self, tripped: bool, active: list[str], state: PlantState) -> None:
        if tripped and self.walker.ticks > 0:
            self._diag.set('command', ERROR, f'no valid command for {self.walker.command_timeout:.3g} s: '
                           'zero torque, holding brake')
        self._diag.set('faults', WARN if active else OK, ('active: ' + ', '.join(active)) if active else 'none active')
        if self._governor_report is not None and self.governor is not None:
            clipped = self.governor.counts['clipped']
            if clipped != self._gov_clipped:  # a clip goes out at once (WARN), the counts with it
                self._gov_clipped = clipped
                self._governor_report.report()
        rate_ticks = max(1, round(1.0 / self.walker.dt))
        if self.walker.ticks % rate_ticks == 0:
            self._diag.set('simulation', OK, 'running', {
                'walk_time': self.walker.t, 'x': state.x, 'y': state.y, 'theta': state.theta, 'v': state.v,
                'omega': state.omega, 'locked': state.locked, 'user_work': state.user_work,
                'gravity_work': state.gravity_work})
            if self._governor_report is not None:
                self._governor_report.report()
            self._diag.publish()


def main(args: list[str] | None = None) -> int:
    """Console entry point: ``ros2 run walkassist_ros mock_hardware``."""
    return run_node(MockHardware, args)


if __name__ == '__main__':
    raise SystemExit(main())
