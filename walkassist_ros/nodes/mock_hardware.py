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
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can
from geometry_msgs.msg import InertiaStamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.can.emulator import Command, EmulatorFaults, WalkerEmulator
from walkassist_ros.can.error_frames import error_frame
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.can.inprocess import InProcessBus
from walkassist_ros.can.protocol import DEVICES, DRIVES, FORCE, SLOPE, Protocol
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.safety import SafetyGovernor
from walkassist_ros.control.terrain import terrain_from_config
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.bus_attachment import ExecutorWaker
from walkassist_ros.nodes.bus_params import bus_param_specs, can_settings
from walkassist_ros.nodes.checks import check_fresh, now_sec, to_sec, to_time_msg, yaw_quaternion
from walkassist_ros.nodes.cia402_drive import cia402_config, drive_emulation_specs
from walkassist_ros.nodes.diagnostics import ERROR, OK, WARN, Diagnostics
from walkassist_ros.nodes.force_sensor import wrench_message
from walkassist_ros.nodes.governor import GOVERNOR_SPECS, GovernorReport, governor_from_values
from walkassist_ros.nodes.params import (
    ParamSpec,
    config_from_values,
    config_param_specs,
    declare_parameters,
    install_validator,
    parameter_values,
)
from walkassist_ros.nodes.slope_sensor import imu_message
from walkassist_ros.nodes.spin import run_node
from walkassist_ros.nodes.wheel_messages import joint_state_message, parse_torque_command
from walkassist_ros.sim.devices import STREAMS, ForceSample, ImuSample, Sample, WheelSample
from walkassist_ros.sim.faults import DelayLine, Dropout, NaNValues, StreamFaults, StuckEncoder, Window
from walkassist_ros.sim.plant import PlantState
from walkassist_ros.sim.plant_params import PLANT_PARAMS, plant_from_values
from walkassist_ros.sim.user import UserForce
from walkassist_ros.sim.walker import SimulatedWalker

__all__ = ['CAN_FAULTS', 'CLOCK_QOS', 'INTERFACES', 'MockHardware', 'main', 'mock_param_specs']

#: /clock: reliable, keep last 1, volatile; matches rclpy's best-effort clock subscription too.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: The sensor streams the faults act on, in the order they are emitted each tick.
_WHEELS = ('wheel_right', 'wheel_left', 'both')
#: The mock's interfaces.
INTERFACES = ('topics', 'devices', 'bus', 'cia402')
#: Bus-level faults of the bus interface (parameter faults.can.kind).
CAN_FAULTS = ('silent', 'bad_checksum', 'counter_jump', 'wrong_dlc', 'fault_bits', 'bus_off')
#: Device of each sample stream on the bus.
_STREAM_DEVICES = {topics.USER_FORCE: (FORCE,), topics.IMU: (SLOPE,), topics.WHEEL_STATES: DRIVES}
#: ground_truth goes out on every n-th tick (the controller's odom rate at 200 Hz samples: 40 Hz).
_TRUTH_EVERY = 5
#: Wall time [s] the lock-step peers must stay matched before the first sample.
_SETTLE = 0.05
#: Period [s, wall] of the lock-step timer: start and timeouts only (the answering command ticks
#: the mock at once), so that it adds few executor wake-ups per tick.
_LOCK_STEP_POLL = 0.01


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------

def plant_param_specs() -> list[ParamSpec]:
    """The plant's own parameters (``plant.*``, read-only) and the user's (``user.*``): sim/plant_params.py."""
    return [ParamSpec(p.name, p.default, p.description, p.unit, p.low, p.high, p.choices,
                      read_only=p.name.startswith('plant.')) for p in PLANT_PARAMS]


def _topic_choice(name: str) -> ParamSpec:
    return ParamSpec(f'faults.{name}.topic', '', f'stream of the {name} fault ("": off)', '',
                     choices=('', *STREAMS))


def _window_specs(name: str) -> list[ParamSpec]:
    return [ParamSpec(f'faults.{name}.start', 0.0, f'walk time at which the {name} fault starts', 's', 0.0, 1e9),
            ParamSpec(f'faults.{name}.duration', 0.0, f'how long the {name} fault lasts (0: never acts)', 's',
                      0.0, 1e9)]


def mock_param_specs() -> list[ParamSpec]:
    """The mock's own parameters (the library Config's come from ``params.config_param_specs``)."""
    return [
        ParamSpec('rate', 200.0, 'tick rate: wheel_states, user_force and imu per second', 'Hz', 200.0, 10000.0,
                  read_only=True),
        ParamSpec('interface', 'topics', 'topics: publish the sensor topics, take wheel_torque_cmd; devices: '
                  'serve in-process sources to the driver and sensor nodes; bus: answer on the CAN bus (bus.*) '
                  'as the drives and sensors do; cia402: the same with CANopen CiA 402 drives (drives.*)', '',
                  choices=INTERFACES, read_only=True),
        *bus_param_specs('virtual', 'walker'),
        *drive_emulation_specs(),
        ParamSpec('drives.rated_torque', 100, "interface cia402: the emulated drives' motor rated torque 0x6076",
                  'mN m', 1, 2 ** 31, read_only=True),
        ParamSpec('use_sim_clock', True, 'own the time: publish /clock and tick as fast as possible (or at '
                  'real-time pace); false: tick at wall-clock pace and stamp with the node clock',
                  read_only=True),
        ParamSpec('real_time', False, 'with use_sim_clock, tick at wall-clock pace', read_only=True),
        ParamSpec('lock_step', True, 'with use_sim_clock and interface topics, wait after each wheel state '
                  'for the torque command stamped like it', read_only=True),
        ParamSpec('lock_step_timeout', 1.0, 'longest wall-clock wait for the answering command', 's', 1e-3, 600.0),
        ParamSpec('start_time', 1.0, 'sim time of the walk start (not 0: a zero stamp reads as unset; a '
                  'multiple of guidance.period keeps the guidance steps where walkassist sim has them)', 's',
                  1e-3, 1e9, read_only=True),
        ParamSpec('start.x', 0.0, 'start position x (default: the s_shape scenario)', 'm', -1e4, 1e4,
                  read_only=True),
        ParamSpec('start.y', 0.0, 'start position y', 'm', -1e4, 1e4, read_only=True),
        ParamSpec('start.theta', math.pi / 2, 'start heading', 'rad', -2 * math.pi, 2 * math.pi, read_only=True),
        ParamSpec('step', 1e-3, 'integrator step (RK4) of the plant', 's', 1e-5, 5e-3, read_only=True),
        ParamSpec('command_timeout', 0.1, 'drive watchdog: no valid command for this long (walk time) gives '
                  'zero torque and the holding brake', 's', 1e-3, 10.0),
        ParamSpec('brake_gain', 50.0, 'holding brake as a friction brake while it stops the walker: '
                  'tau = -brake_gain w, clipped to guidance.torque_limit', 'N m s/rad', 1e-3, 1000.0,
                  read_only=True),
        ParamSpec('autostart', True, 'start ticking at once; false: publish nothing until start() is called or '
                  'the parameter is set to true (setting it false later has no effect)'),
        ParamSpec('history', False, 'keep the time series of the true state (SimulatedWalker.history)',
                  read_only=True),
        ParamSpec('ground_truth', False, 'publish the true pose and speeds on ground_truth (nav_msgs/Odometry, '
                  'every 5th tick)', read_only=True),
        ParamSpec('max_clock_jump', 1.0, 'without use_sim_clock: a node-clock step beyond this (or backwards) is '
                  'not integrated, sim time is re-based onto the clock', 's', 0.01, 60.0, read_only=True),
        *plant_param_specs(),
        ParamSpec('sensors.encoder_counts', 0, 'encoder counts per wheel revolution (0: ideal)', '', 0, 10**9,
                  read_only=True),
        ParamSpec('sensors.force_noise', 0.0, 'force sensor noise, a fraction of F drawn each reading', '',
                  0.0, 0.99, read_only=True),
        ParamSpec('sensors.accel_noise', 0.0, 'accelerometer white noise per axis', 'm/s^2', 0.0, 100.0,
                  read_only=True),
        ParamSpec('sensors.gyro_noise', 0.0, 'yaw-rate gyro white noise per reading (each axis)', 'rad/s', 0.0, 10.0,
                  read_only=True),
        ParamSpec('sensors.gyro_bias', 0.0, 'yaw-rate gyro bias', 'rad/s', -1.0, 1.0, read_only=True),
        ParamSpec('sensors.seed', 0, 'seed of the sensor noise and of the reordering', '', 0, 2**31 - 1,
                  read_only=True),
        _topic_choice('dropout'), *_window_specs('dropout'),
        _topic_choice('nan'), *_window_specs('nan'),
        ParamSpec('faults.stuck_encoder.wheel', '', 'wheel whose encoder sticks ("": off)', '',
                  choices=('', *_WHEELS)),
        *_window_specs('stuck_encoder'),
        _topic_choice('delay'),
        ParamSpec('faults.delay.delay', 0.0, "delay of the stream's messages", 's', 0.0, 10.0),
        ParamSpec('faults.delay.reorder_probability', 0.0, 'chance that a message swaps with the next one', '',
                  0.0, 1.0),
        *_window_specs('delay'),
        ParamSpec('faults.can.kind', '', 'bus-level fault of the bus interface ("": off): silent, bad_checksum, '
                  "counter_jump, wrong_dlc (the device's frames), fault_bits (its Fault* bits set), bus_off "
                  '(error frames, no frames get through)', '', choices=('', *CAN_FAULTS)),
        ParamSpec('faults.can.device', 'drives', 'device of the bus fault', '', choices=(*DEVICES, 'drives', 'all')),
        *_window_specs('can'),
    ]


def _window(values: Mapping[str, Any], name: str, on: bool) -> Window:
    if not on or values[f'faults.{name}.duration'] <= 0.0:
        return Window()
    return Window(float(values[f'faults.{name}.start']), float(values[f'faults.{name}.duration']))


def build_user(values: Mapping[str, Any]) -> UserForce:
    """The user force model from parameter values (raises ParameterError)."""
    return plant_from_values({k: v for k, v in values.items() if k.startswith('user.')}, Config()).user


def build_faults(values: Mapping[str, Any]) -> tuple[dict[str, StreamFaults[Sample]], tuple[StuckEncoder, ...]]:
    """Per-stream faults and the two encoders' stuck faults from parameter values (raises ParameterError)."""
    faults: dict[str, StreamFaults[Sample]] = {}
    for topic in STREAMS:
        delay_on = values['faults.delay.topic'] == topic
        faults[topic] = StreamFaults(
            Dropout(_window(values, 'dropout', values['faults.dropout.topic'] == topic)),
            NaNValues(_window(values, 'nan', values['faults.nan.topic'] == topic)),
            DelayLine(values['faults.delay.delay'] if delay_on else 0.0,
                      values['faults.delay.reorder_probability'] if delay_on else 0.0,
                      seed=int(values['sensors.seed']) + 2, window=_window(values, 'delay', delay_on)))
    wheel = values['faults.stuck_encoder.wheel']
    stuck = tuple(StuckEncoder(_window(values, 'stuck_encoder', wheel in (name, 'both')))
                  for name in topics.WHEEL_NAMES)
    return faults, stuck


def build_walker(values: Mapping[str, Any], start_time: float | None = None,
                 governor: SafetyGovernor | None = None) -> SimulatedWalker:
    """The simulated walker from the mock's parameter values (raises ParameterError with the reason)."""
    config = config_from_values(values)
    plant = plant_from_values(values, config)
    terrain = plant.terrain or terrain_from_config(config.terrain, config.base_dir)
    robot = plant.robot
    # the friction brake must not make the RK4 step unstable: |lambda| h <= 2.5
    stiff = 2.0 * values['brake_gain'] / (robot.mass * robot.wheel_radius ** 2) * values['step']
    if stiff > 2.5:
        msg = (f'brake_gain {values["brake_gain"]} N m s/rad is too stiff for step {values["step"]} s '
               f'(2 K h / (m r^2) = {stiff:.3g} > 2.5)')
        raise ParameterError(msg)
    faults, stuck = build_faults(values)
    return SimulatedWalker(
        config, terrain, Pose2D(values['start.x'], values['start.y'], values['start.theta']), plant.user,
        rate=values['rate'], step=values['step'],
        start_time=values['start_time'] if start_time is None else start_time,
        encoder_counts=int(values['sensors.encoder_counts']), force_noise=values['sensors.force_noise'],
        accel_noise=values['sensors.accel_noise'], seed=int(values['sensors.seed']),
        command_timeout=values['command_timeout'], brake_gain=values['brake_gain'],
        faults=faults, stuck=stuck, history=bool(values['history']), governor=governor,  # type: ignore[arg-type]
        gyro_noise=values['sensors.gyro_noise'], gyro_bias=values['sensors.gyro_bias'], plant_robot=plant.robot)


def _cross_check(values: dict[str, Any]) -> str | None:
    try:
        build_user(values)
        build_faults(values)
    except ParameterError as err:
        return str(err)
    return None


# ---------------------------------------------------------------------------------------------
# In-process devices
# ---------------------------------------------------------------------------------------------

class _SendTap:
    """The emulator's bus for sending: notes the id of every frame sent, then sends it on the real bus."""

    def __init__(self, bus: can.BusABC, sent: set[int]) -> None:
        self._bus = bus
        self._sent = sent

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` on the real bus and note its id."""
        self._bus.send(msg, timeout)
        self._sent.add(msg.arbitration_id)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


class _Slot:
    """The newest sample of a device, taken by its reader (thread-safe)."""

    def __init__(self, lock: threading.Lock) -> None:
        self._lock = lock
        self._item: Any = None

    def put(self, item: Any) -> None:
        with self._lock:
            self._item = item

    def read(self) -> Any:
        """The newest sample since the previous call, or None."""
        with self._lock:
            item, self._item = self._item, None
        return item


class _Drive:
    """The mock's wheel drives as a :class:`~walkassist_ros.nodes.sources.WheelDrive`."""

    def __init__(self, slot: _Slot, apply: Callable[[float, float, bool], None]) -> None:
        self._slot = slot
        self._apply = apply

    def read(self) -> WheelSample | None:
        """The newest feedback since the previous call, or None."""
        return self._slot.read()

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        """Torques [N m] and the holding-brake request, applied from the current tick on."""
        self._apply(tau_r, tau_l, hold)


# ---------------------------------------------------------------------------------------------
# The node
# ---------------------------------------------------------------------------------------------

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
        install_validator(self, self._specs, cross_check=_cross_check, on_change=self._on_params)
        self._lock = threading.RLock()
        self._devices = values['interface'] == 'devices'
        self._bus_mode = values['interface'] in ('bus', 'cia402')
        #: The CiA 402 drives (interface ``cia402``), and the SYNC the lock-step awaits (its count).
        self.drives402: Any = None
        self._expect_sync: int | None = None
        #: Cleared when a SYNC is awaited, set once that tick's samples are out: the drives sample them.
        self._samples_ready = threading.Event()
        self._samples_ready.set()
        self._lock_step = self._sim_clock and bool(values['lock_step']) and not self._devices
        self._real_time = bool(values['real_time']) or not self._sim_clock
        self._diag = Diagnostics(self, hardware_id='mock_hardware')
        self._governor_report = GovernorReport(self._diag, self.governor) if self.governor is not None else None
        self._gov_clipped = 0
        self._clock_pub = self.create_publisher(ClockMsg, topics.CLOCK, CLOCK_QOS) if self._sim_clock else None
        self._truth_pub = (self.create_publisher(Odometry, topics.GROUND_TRUTH, topics.CONTROL_QOS)
                           if values['ground_truth'] else None)
        self._truth_msg = Odometry()
        self._truth_msg.header.frame_id = topics.FRAME_ODOM
        self._truth_msg.child_frame_id = topics.FRAME_BASE
        self._init_interface(values, bus)
        self._accel_variance = max(values['sensors.accel_noise'] ** 2, 1e-6)
        self._gyro_variance = max(values['sensors.gyro_noise'] ** 2, 1e-6)
        self._started = False
        self._enabled = bool(values['autostart'])
        self._awaiting: tuple[int, int] | None = None
        self._await_since = 0.0
        self._next_due = 0.0
        self._last_clock_kick = 0.0
        self._ready_since: float | None = None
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
        self._pubs: dict[str, Any] = {}
        self._slots: dict[str, _Slot] = {}
        self._cmd_sub = None
        #: The bus side (interface ``bus``): the emulated drives and sensors, and the bus faults to inject
        #: (merged each tick with the ``faults.can.*`` parameters and the stream faults).
        self.emulator: WalkerEmulator | None = None
        self.bus_faults = EmulatorFaults()
        self._bus: can.BusABC | None = None
        self._own_bus = False
        self._bus_waiting = False
        self._bus_answered = False
        self._answer_lock = threading.Lock()
        self._tick_lock = threading.RLock()
        self._answered: set[str] = set()
        self._bus_latest: dict[str, Sample] = {}
        self._bus_off = False
        self._bus_commands = 0
        if self._devices:
            dev_lock = threading.Lock()
            self._slots = {topic: _Slot(dev_lock) for topic in STREAMS}
        elif self._bus_mode:
            self._setup_bus(values, bus)
        else:
            self._pubs = {
                topics.USER_FORCE: self.create_publisher(WrenchStamped, topics.USER_FORCE, topics.CONTROL_QOS),
                topics.IMU: self.create_publisher(Imu, topics.IMU, topics.CONTROL_QOS),
                topics.WHEEL_STATES: self.create_publisher(JointState, topics.WHEEL_STATES, topics.CONTROL_QOS),
            }
            self._cmd_sub = self.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, self._on_command,
                                                     topics.CONTROL_QOS)
            # the controller's announced load: the governor's envelope is for it (never beyond its payload)
            self._load_sub = self.create_subscription(InertiaStamped, topics.LOAD, self._on_load, topics.CONTROL_QOS)

    # -- bus interface --------------------------------------------------------------------------
    def _setup_bus(self, values: Mapping[str, Any], bus: can.BusABC | None) -> None:
        """Open the bus (or take ``bus``) and put the emulated drives and sensors on it."""
        settings = can_settings(values, DEVICES)
        try:
            link_protocol = Protocol.load(settings.dbc)
        except CanLayerError as err:
            msg = f'parameter bus.dbc: {err}'
            raise ParameterError(msg) from err
        try:
            self._bus = bus if bus is not None else settings.bus.open()
        except CanLayerError as err:
            msg = f'mock_hardware cannot open its bus: {err}'
            raise ParameterError(msg) from err
        self._own_bus = bus is None
        self._protocol = link_protocol
        cia402 = values['interface'] == 'cia402'
        self.emulator = WalkerEmulator(
            self._bus, link_protocol, wheels=self._emu_wheels, force=self._emu_force,
            specific_force=self._emu_accel, on_command=self._on_bus_command, clock=lambda: self.walker.stamp,
            watchdog=float(values['command_timeout']), counts_per_rev=int(values['bus.counts_per_rev']),
            devices=(FORCE, SLOPE) if cia402 else DEVICES, listen=not cia402)
        if cia402:
            self._setup_cia402(values)
        elif self._own_bus and isinstance(self._bus, InProcessBus):
            self._bus.skip(self.emulator.ignored_ids)  # its own bus: only the commands need wake its receiver
        # the emulator's Notifier reads the bus itself; its sends go through a tap that notes the ids
        self._sent_ids: set[int] = set()
        self.emulator.bus = _SendTap(self._bus, self._sent_ids)
        lay = link_protocol.layout
        self._feedback_ids = {link_protocol.frame(lay.drive(d).feedback).frame_id for d in DRIVES}
        self._wake = ExecutorWaker(self, self._on_bus_answer)

    def _setup_cia402(self, values: Mapping[str, Any]) -> None:
        """The drives as CiA 402 drives on the same bus (their receive thread reads it for both emulators)."""
        from walkassist_ros.can.cia402_emulator import Cia402Emulator

        cfg = cia402_config(values, rpdo_deadline=0.1)
        assert self._bus is not None
        try:
            self.drives402 = Cia402Emulator(
                self._bus, wheels=self._emu_wheels, node_ids=cfg.node_ids, eds=cfg.eds, units=cfg.units,
                directions=cfg.directions, rated_torque=int(values['drives.rated_torque']), master_id=cfg.master_id,
                on_command=self._on_402_command, on_sync=self._on_402_sync, clock=lambda: self.walker.stamp)
        except CanLayerError as err:
            msg = f'parameter drives.eds: {err}'
            raise ParameterError(msg) from err
        self._sync_period = cfg.sync_period

    def _arm_exchange(self, stamp: float) -> None:
        """Before the clock reaches ``stamp`` [s]: if a SYNC falls there, await it and both drives' answers."""
        k = stamp / self._sync_period
        if abs(k - round(k)) > 1e-6 or not self._lock_step or self._real_time:
            return
        with self._answer_lock:
            self._expect_sync = self.drives402.drive(DRIVES[0]).syncs + 1
            self._samples_ready.clear()
            self._answered = set()
            self._bus_answered = False
            self._bus_waiting = True
            self._await_since = time.monotonic()

    def _answer_402(self, device: str) -> None:
        """A drive answered the awaited SYNC (an RPDO after it, or nothing to answer): once both did, wake."""
        with self._answer_lock:
            self._answered.add(device)
            done = self._bus_waiting and not self._bus_answered and all(d in self._answered for d in DRIVES)
            if done:
                self._bus_answered = True
        if done:
            self._wake()

    def _on_402_sync(self, device: str, sent: bool, syncs: int) -> None:
        """A drive took a SYNC (receive thread); one that sent no TPDOs has nothing to be answered."""
        expect = self._expect_sync
        if not sent and expect is not None and syncs >= expect:
            self._answer_402(device)

    def _on_402_command(self, cmd: Any) -> None:
        """A drive accepted an RPDO (receive thread)."""
        with self._answer_lock:
            self._bus_commands += 1
        expect = self._expect_sync
        if expect is not None and cmd.sync >= expect:
            self._answer_402(cmd.device)

    def _applied(self) -> Any:
        """What the emulated drives apply now (DBC or CiA 402)."""
        if self.drives402 is not None:
            return self.drives402.applied(self.walker.stamp)
        assert self.emulator is not None
        return self.emulator.applied(self.walker.stamp)

    def _emu_wheels(self) -> tuple[tuple[float, float], tuple[float, float]]:
        if self.drives402 is not None:
            self._samples_ready.wait(1.0)  # a SYNC at this tick's instant samples this tick's wheels
        s = self._bus_latest.get(topics.WHEEL_STATES)
        if not isinstance(s, WheelSample):
            return (math.nan, math.nan), (math.nan, math.nan)
        return (s.position[0], s.velocity[0]), (s.position[1], s.velocity[1])

    def _emu_force(self) -> float:
        s = self._bus_latest.get(topics.USER_FORCE)
        return s.force if isinstance(s, ForceSample) else math.nan

    def _emu_accel(self) -> tuple[float, float, float]:
        s = self._bus_latest.get(topics.IMU)
        return s.accel if isinstance(s, ImuSample) else (math.nan, math.nan, math.nan)

    def _on_bus_command(self, cmd: Command) -> None:
        """A drive got a valid command (emulator's Notifier thread): the lock-step answer once both did."""
        with self._answer_lock:
            self._bus_commands += 1
            self._answered.add(cmd.device)
            done = self._bus_waiting and not self._bus_answered and all(d in self._answered for d in DRIVES)
            if done:
                self._bus_answered = True
        if done:
            self._wake()

    def _on_bus_answer(self) -> None:
        """Both drives answered the feedback (executor thread): integrate on at once, until the next exchange."""
        with self._tick_lock:
            self._answer_in()

    def _answer_in(self) -> None:
        with self._answer_lock:
            if not self._bus_answered:
                return
            self._bus_answered = False
            self._bus_waiting = False
        if self._diag.level('lock_step') == WARN:
            self._diag.set('lock_step', OK, 'commands answer the feedback again')
        self._run_to_exchange()

    def _run_to_exchange(self) -> None:
        """Tick until a tick puts frames on the bus (the next feedback exchange; at most a DBC cycle)."""
        for _ in range(1000):
            sent = self._tick()
            if self._bus_waiting or sent > 0:
                break
        self._next_due = time.monotonic() + self.walker.dt

    def _can_fault_now(self) -> tuple[str, tuple[str, ...]] | None:
        """The ``faults.can.*`` fault acting at the current walk time: (kind, devices), or None."""
        p = self._p
        kind = p['faults.can.kind']
        if not kind or not _window(p, 'can', True).active(self.walker.t):
            return None
        dev = p['faults.can.device']
        devices = DRIVES if dev == 'drives' else DEVICES if dev == 'all' else (dev,)
        return kind, devices

    def _compose_faults(self, emitted: set[str], fault: tuple[str, tuple[str, ...]] | None) -> EmulatorFaults:
        inj = self.bus_faults
        out = EmulatorFaults(silent=set(inj.silent), bad_checksum=set(inj.bad_checksum),
                             counter_jump=set(inj.counter_jump), wrong_dlc=set(inj.wrong_dlc),
                             fault_bits={k: set(v) for k, v in inj.fault_bits.items()})
        for topic in STREAMS:
            if topic not in emitted:  # dropped or held back by a stream fault: the device says nothing
                out.silent |= set(_STREAM_DEVICES[topic])
        if fault is not None:
            kind, devices = fault
            if kind in ('silent', 'bus_off'):
                out.silent |= set(DEVICES if kind == 'bus_off' else devices)
            elif kind == 'fault_bits':
                for dev in devices:
                    spec = next(iter(self._protocol.frames_of(dev).values()))
                    primary = [f for r, f in self._protocol.frames_of(dev).items() if r in ('feedback', 'data')]
                    bits = (primary[0] if primary else spec).fault_signals
                    if bits:
                        out.fault_bits.setdefault(dev, set()).add(bits[0])
            else:
                getattr(out, kind).update(devices)
        return out

    def _feedback_intact(self, faults: EmulatorFaults) -> bool:
        """Both drives' feedback frames go out unharmed (so the driver will publish and be answered)."""
        lay = self._protocol.layout
        for dev in DRIVES:
            spec = self._protocol.frame(lay.drive(dev).feedback)
            for which in (faults.silent, faults.bad_checksum, faults.counter_jump, faults.wrong_dlc):
                if faults.hits(which, spec, dev):
                    return False
            if faults.fault_bits.get(dev):
                return False
        return True

    def _emit_bus(self, samples: list[tuple[str, Sample]], stamp: float) -> int:
        """Hand the samples to the emulator and send what is due at ``stamp``; the number of frames sent."""
        assert self.emulator is not None and self._bus is not None
        emitted = set()
        for topic, sample in samples:
            self._bus_latest[topic] = sample
            emitted.add(topic)
        fault = self._can_fault_now()
        faults = self._compose_faults(emitted, fault)
        self.emulator.faults = faults
        bus_off = fault is not None and fault[0] == 'bus_off'
        try:
            if bus_off:
                self._bus.send(error_frame(bus_off=True))
            elif self._bus_off:
                self._bus.send(error_frame(restarted=True, active=True))
        except Exception as exc:  # noqa: BLE001 - the mock keeps going
            self.get_logger().debug(f'error frame not sent: {exc}')
        self._bus_off = bus_off
        if self.drives402 is not None:
            self._samples_ready.set()
            self.emulator.tick(stamp + 0.25 * self.walker.dt)  # the sensors
            self.drives402.tick(stamp)  # heartbeats, the drives' watch of the master
            with self._answer_lock:
                return 1 if self._bus_waiting else 0
        wait = self._lock_step and not self._real_time and self._feedback_intact(faults)
        with self._answer_lock:
            self._answered = set()
            self._bus_answered = False
            self._bus_waiting = False
        self._sent_ids.clear()
        # a quarter tick late: the DBC cycles fall on the tick grid despite rounding
        sent = self.emulator.tick(stamp + 0.25 * self.walker.dt)
        if wait and self._feedback_ids <= self._sent_ids:
            self._await_since = time.monotonic()
            with self._answer_lock:
                self._bus_waiting = True
        return sent

    def destroy_node(self) -> None:
        """Stop the emulator (and shut the bus down if the mock opened it), then destroy the node."""
        if self.emulator is not None:
            self._wake.closed = True
            self.emulator.stop()
        if self.drives402 is not None:
            self.drives402.stop()
        if self._bus is not None and self._own_bus:
            try:
                self._bus.shutdown()
            except Exception:  # noqa: BLE001, S110 - best effort at shutdown
                pass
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

    def force_source(self) -> _Slot:
        """The handle force sensor as a ForceSource (interface ``devices``)."""
        return self._device(topics.USER_FORCE)

    def imu_source(self) -> _Slot:
        """The slope sensor as an ImuSource (interface ``devices``)."""
        return self._device(topics.IMU)

    def wheel_drive(self) -> _Drive:
        """The wheel drives as a WheelDrive (interface ``devices``)."""
        return _Drive(self._device(topics.WHEEL_STATES), self._apply_command)

    def _device(self, topic: str) -> _Slot:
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
                if self.emulator is not None:
                    self.emulator.watchdog = float(values['command_timeout'])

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
        if self._pubs[topics.WHEEL_STATES].get_subscription_count() < 1:
            return False
        if self._cmd_sub is None or self._cmd_sub.get_publisher_count() < 1:
            return False
        readers = [(self._pubs[topics.USER_FORCE], topics.USER_FORCE), (self._pubs[topics.IMU], topics.IMU),
                   (self._pubs[topics.WHEEL_STATES], topics.WHEEL_STATES)]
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
                        self._clock_pub.publish(ClockMsg(clock=to_time_msg(self.walker.stamp)))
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
        with self._answer_lock:
            waiting, answered = self._bus_waiting, self._bus_answered
        if waiting:
            if answered or wall - self._await_since < self._p['lock_step_timeout']:
                return
            self.counts['lock_step_timeouts'] += 1
            self._diag.set('lock_step', WARN, f'no command answered the feedback within '
                           f'{self._p["lock_step_timeout"]:.3g} s: went on with the last command',
                           {'timeouts': self.counts['lock_step_timeouts']})
            with self._answer_lock:
                self._bus_waiting = False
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
            if self.emulator is not None:
                a = self._applied()
                self.walker.set_drive(a.tau_r, a.tau_l, a.hold_r, a.hold_l)
            if self.drives402 is not None:
                self._arm_exchange(self.walker.stamp + self.walker.dt if stamp is None else stamp)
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
        stamp_msg = to_time_msg(walker.stamp)
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=stamp_msg))
        if self._truth_pub is not None and walker.ticks % _TRUTH_EVERY == 0:
            self._publish_truth(stamp_msg, state)
        if self.emulator is not None:
            sent = self._emit_bus(samples, walker.stamp)
            a = self._applied()
            fault = self._can_fault_now()
            if fault is not None:
                active = [*active, f'can_{fault[0]}({",".join(fault[1])})']
            with self._answer_lock:
                n = self._bus_commands
            if n != self.counts['commands']:
                self.counts['commands'] = n
                self._diag.set('command', OK, 'commands arriving')
            self._report(a.watchdog_r or a.watchdog_l, active, state)
            return sent
        awaited: tuple[int, int] | None = None
        for topic, sample in samples:
            if self._devices:
                self._slots[topic].put(sample)
                continue
            stamp = to_time_msg(sample.stamp) if sample.stamp is not None else stamp_msg
            if isinstance(sample, ForceSample):
                self._pubs[topic].publish(wrench_message(sample.force, stamp))
            elif isinstance(sample, ImuSample):
                self._pubs[topic].publish(imu_message(sample.accel, sample.gyro, stamp,
                                                      accel_variance=self._accel_variance,
                                                      gyro_variance=self._gyro_variance))
            else:
                self._pubs[topic].publish(joint_state_message(sample, stamp))
                awaited = (stamp.sec, stamp.nanosec)
        if self._lock_step and awaited is not None:
            self._awaiting = awaited
            self._await_since = time.monotonic()
        self._report(tripped, active, state)
        return 0

    def _publish_truth(self, stamp: Any, state: PlantState) -> None:
        """The true pose [m, rad] and speeds [m/s, rad/s] on ground_truth (the message reused)."""
        msg = self._truth_msg
        msg.header.stamp = stamp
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
