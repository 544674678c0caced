"""The node graph through the CAN layer: mock_hardware on a bus, the real can_driver, force_sensor, slope_sensor.

:func:`build_can_hardware` builds, on one rclpy Context, the hardware side of the graph
as it runs on the robot, with the mock walker in place of the devices: ``mock_hardware``
with ``interface: bus`` (the drives and sensors answered by
:class:`~walkassist_ros.can.emulator.WalkerEmulator` on the simulated walker, at their DBC
rates, with the drives' watchdog) and the real ``can_driver``, ``force_sensor`` and
``slope_sensor`` with ``source: can``, all on one python-can virtual channel (each node
its own bus instance and Notifier, as separate processes would have). graph.py's
``run_graph`` calls it in place of the topic-level mock (docs/nodes.md, "Requests from
CAN"); :func:`run_can_graph` is that run, for the tests and until graph.py is wired.

Determinism in one process, on simulated time: the mock ticks the plant and the
emulator together (lock-step over the bus: after a tick that put both drives' feedback
frames on the bus it waits, at most ``lock_step_timeout`` s of wall time, until both
drives received a command, then integrates on). The receive stamps of the CAN nodes
come from ``clock`` = the mock's sim time (exact sample times, so the controller's
slot logic and odometry see the same stamps as at topic level) rather than from the
node clocks, which follow /clock a message late. What stays non-deterministic: the
Notifier threads decide whether the force and slope readings of a sample reach the
controller before or after its wheel states, so a torque may use the force of the
previous frame (10 ms older); the run's figures vary in the last digits, within the
tolerances the tests state.

:func:`bench_can_latency` measures the latency from a drive feedback frame to the
torque frame it causes, through can_driver, mpc_controller (and the sensors) in one
process.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
import rclpy
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter

from walkassist_ros.can.emulator import Command, WalkerEmulator
from walkassist_ros.can.protocol import DRIVES, Protocol
from walkassist_ros.control.params import Config, load_config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.sim.walk import SCENARIOS, Scenario

__all__ = ['CanHardware', 'bench_can_latency', 'build_can_hardware', 'can_bus_parameters', 'run_can_graph',
           'unique_channel']

_seq = itertools.count()


def unique_channel(prefix: str = 'walker') -> str:
    """A virtual-bus channel name of its own (process id and a counter), so that runs do not meet."""
    return f'{prefix}-{os.getpid()}-{next(_seq)}'


def can_bus_parameters(interface: str = 'virtual', channel: str = 'walker', bitrate: int = 500000,
                       **extra: Any) -> list[Parameter]:
    """``bus.*`` parameter overrides (plus ``extra`` name=value, dots as '__')."""
    params = [Parameter('bus.interface', value=interface), Parameter('bus.channel', value=channel),
              Parameter('bus.bitrate', value=int(bitrate))]
    return params + [Parameter(k.replace('__', '.'), value=v) for k, v in extra.items()]


@dataclass
class CanHardware:
    """The hardware side of the CAN graph: the mock on the bus and the three driver nodes."""

    mock: Any
    driver: Any
    force: Any
    slope: Any
    channel: str
    nodes: list[Node] = field(default_factory=list)
    #: The drives' protocol: dbc, or cia402 (CANopen drives, brought up before the walk).
    protocol: str = 'dbc'

    def ready(self) -> bool:
        """The drives can be commanded: always for the DBC; CiA 402: both drives brought up by can_driver."""
        if self.protocol != 'cia402':
            return True
        master = self.driver.can_drive.link.driver
        return master is not None and master.configured()

    def start(self) -> None:
        """Start the mock's walk (built with ``autostart: false``)."""
        self.mock.start()


def build_can_hardware(context: rclpy.context.Context, config: Config, start: Pose2D, *,
                       channel: str | None = None, rate: float = 200.0, real_time: bool = False,
                       mock_overrides: Sequence[Parameter] = (), node_overrides: Sequence[Parameter] = (),
                       sim_time: bool = True, history: bool = True, protocol: str = 'dbc') -> CanHardware:
    """mock_hardware (interface bus, ``autostart: false``) and can_driver, force_sensor, slope_sensor on it.

    All on the virtual channel ``channel`` (default: :func:`unique_channel`). On simulated
    time (the mock publishes /clock; the three nodes use it and take their CAN receive
    stamps from the mock's sim time) unless ``sim_time`` is false. Call
    :meth:`CanHardware.start` once the controller has its route (and :meth:`CanHardware.ready`).
    ``protocol`` cia402: the mock's drives are CANopen CiA 402 drives (interface cia402), can_driver
    their master (``drives.protocol: cia402``), the sensors ignore the CANopen ids. On an exception
    the nodes built so far are destroyed.
    """
    if protocol not in ('dbc', 'cia402'):
        msg = f"protocol must be 'dbc' or 'cia402', got {protocol!r}"
        raise ValueError(msg)
    cia402 = protocol == 'cia402'
    from walkassist_ros.nodes.can_driver import CanDriver
    from walkassist_ros.nodes.force_sensor import ForceSensor
    from walkassist_ros.nodes.graph import parameters_of
    from walkassist_ros.nodes.mock_hardware import MockHardware
    from walkassist_ros.nodes.slope_sensor import SlopeSensor

    channel = channel or unique_channel()
    bus = can_bus_parameters('virtual', channel)
    nodes: list[Node] = []
    try:
        mock = MockHardware(context=context, parameter_overrides=[
            *parameters_of(config, start__x=start.x, start__y=start.y, start__theta=start.theta,
                           rate=float(rate), real_time=bool(real_time), history=history, autostart=False,
                           interface='cia402' if cia402 else 'bus', use_sim_clock=bool(sim_time)),
            *bus, *mock_overrides])
        nodes.append(mock)
        common = [*bus, Parameter('source', value='can'), Parameter('use_sim_time', value=bool(sim_time)),
                  *([Parameter('bus.canopen', value=True)] if cia402 else []), *node_overrides]
        clock: Callable[[], float] | None = (lambda: mock.sim_time) if sim_time else None
        robot = config.robot  # the governor in can_driver judges with the run's own mode and robot
        driver = CanDriver(context=context, clock=clock, parameter_overrides=[
            *common, Parameter('torque_limit', value=float(config.guidance.torque_limit)),
            Parameter('mode', value=config.mode.value), Parameter('robot.mass', value=float(robot.mass)),
            Parameter('robot.wheel_radius', value=float(robot.wheel_radius)),
            Parameter('robot.gravity', value=float(robot.gravity)),
            *([Parameter('drives.protocol', value='cia402')] if cia402 else [])])
        nodes.append(driver)
        force = ForceSensor(context=context, clock=clock, parameter_overrides=common)
        nodes.append(force)
        slope = SlopeSensor(context=context, clock=clock, parameter_overrides=common)
        nodes.append(slope)
    except Exception:
        for node in nodes:
            node.destroy_node()
        raise
    return CanHardware(mock, driver, force, slope, channel, nodes, protocol)


def run_can_graph(scenario: str | Scenario = 's_shape', config: Config | None = None, *,
                  executor: str = 'events', timeout: float = 300.0, mock_overrides: Sequence[Parameter] = (),
                  until: float | None = None, channel: str | None = None) -> Any:
    """``run_graph`` through the CAN layer (``hardware='can'``): a GraphResult."""
    from walkassist_ros.nodes.graph import run_graph

    return run_graph(scenario, config, executor=executor, timeout=timeout, mock_overrides=mock_overrides,
                     until=until, hardware='can', channel=channel)


# -------------------------------------------------------------------------------------------------
# Benchmark (called by `walkassist bench`; no timing assertions in tests)
# -------------------------------------------------------------------------------------------------

def bench_can_latency(samples: int = 1000, executor: str = 'events', config: Config | None = None,
                      period: float = 0.01, switch_interval: float | None = None) -> dict[str, Any]:
    """Latency [ms] from a drive feedback frame to the torque frames it causes, through the ROS nodes.

    One process, wall-clock time: a bench thread plays the walker's devices
    (:class:`WalkerEmulator` on a virtual bus: both drives' feedback at 0.3 m/s, heartbeats,
    force 10 N, slope sensor level) every ``period`` s; can_driver (source can) publishes
    wheel_states from the feedback pair, mpc_controller (with the planner's S-shaped route,
    force_sensor and slope_sensor on the same bus) answers with wheel_torque_cmd, can_driver
    sends the two torque frames, the emulator's Notifier receives them.

    ``bus_ms`` (the budget's measure): bus timestamp of the second torque frame - bus
    timestamp of the second feedback frame, as a CAN analyser on the bus would see them
    (the virtual bus stamps a frame with time.time() as it is sent). ``all_ms``: end to end
    in this process, from the start of the tick that sent the feedback to the emulator's
    receive thread holding both torque frames: it adds the stand-in devices' own Python
    work (encoding every frame of the tick, their receive thread's wake-up), which on the
    walker runs in the drives, not on the robot PC. p50/p99/max over all answered samples
    and over those whose wheel state ran a guidance step.

    ``switch_interval`` [s]: the interpreter's thread switch interval during the run (restored
    after; None: Python's 5 ms). The frames cross two Notifier threads; measured, 0.5 ms changed
    the tail little (docs/nodes.md, "CAN").
    """
    import sys

    old_switch = sys.getswitchinterval()
    if switch_interval is not None:
        sys.setswitchinterval(switch_interval)
    from walkassist_ros.nodes.can_driver import CanDriver
    from walkassist_ros.nodes.force_sensor import ForceSensor
    from walkassist_ros.nodes.graph import (
        _wait_for_route,
        latency_stats,
        make_executor,
        parameters_of,
        split_latencies,
    )
    from walkassist_ros.nodes.mpc_controller import MpcController
    from walkassist_ros.nodes.planner import Planner
    from walkassist_ros.nodes.slope_sensor import SlopeSensor

    config = config or load_config()
    sc = SCENARIOS['s_shape']
    channel = unique_channel('bench')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    nodes: list[Node] = []
    ex: Executor | None = None
    dev_bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    emu: WalkerEmulator | None = None
    try:
        bus_params = can_bus_parameters('virtual', channel)
        driver = CanDriver(context=ctx, parameter_overrides=[
            *bus_params, Parameter('torque_limit', value=float(config.guidance.torque_limit))])
        nodes.append(driver)
        nodes.append(ForceSensor(context=ctx, parameter_overrides=bus_params))
        nodes.append(SlopeSensor(context=ctx, parameter_overrides=bus_params))
        controller = MpcController(context=ctx, parameter_overrides=parameters_of(
            config, initial_pose__x=sc.start.x, initial_pose__y=sc.start.y, initial_pose__theta=sc.start.theta,
            pose_file=''))
        nodes.append(controller)
        nodes.append(Planner(context=ctx, parameter_overrides=parameters_of(
            config, goal__enabled=True, goal__x=sc.goal.x, goal__y=sc.goal.y, goal__theta=sc.goal.theta,
            start__from_odom=False, start__x=sc.start.x, start__y=sc.start.y, start__theta=sc.start.theta)))
        ex = make_executor(executor, ctx)
        for node in nodes:
            ex.add_node(node)
        _wait_for_route(controller, ex)

        w = 0.3 / config.robot.wheel_radius
        angle = [0.0]
        answered: set[str] = set()
        got = threading.Event()
        t_cmd = [0.0]
        t_bus = [0.0]
        lock = threading.Lock()

        frame_times: dict[str, float] = {}

        def on_command(cmd: Command) -> None:
            with lock:
                answered.add(cmd.device)
                frame_times[cmd.device] = cmd.frame_time
                if all(d in answered for d in DRIVES) and not got.is_set():
                    t_cmd[0] = time.perf_counter()
                    t_bus[0] = max(frame_times[d] for d in DRIVES)
                    got.set()

        emu = WalkerEmulator(dev_bus, Protocol.load(), wheels=lambda: ((angle[0], w), (angle[0], w)),
                             force=lambda: 10.0, specific_force=lambda: (0.0, 0.0, config.robot.gravity),
                             on_command=on_command)
        lat: list[tuple[float, bool]] = []
        bus_lat: list[tuple[float, bool]] = []
        done = threading.Event()
        steps = [0]

        def play() -> None:
            """The devices: one exchange per ``period`` s of wall time."""
            t_next = time.perf_counter() + 0.3
            for k in range(samples + 20):
                while (d := t_next - time.perf_counter()) > 0:
                    time.sleep(min(d, 0.001))
                t_next += period
                angle[0] += w * period
                with lock:
                    answered.clear()
                    got.clear()
                t0 = time.perf_counter()
                emu.tick(time.monotonic())
                if got.wait(period * 0.9) and k >= 20:  # the first 20: warm-up (the drivers' startup back-off)
                    before, steps[0] = steps[0], controller._step_count  # noqa: SLF001
                    stepped = before != steps[0]
                    lat.append(((t_cmd[0] - t0) * 1e3, stepped))
                    fed = max(emu.sent_at[(d, 'feedback')] for d in DRIVES)
                    bus_lat.append(((t_bus[0] - fed) * 1e3, stepped))
            done.set()

        thread = threading.Thread(target=play, name='bench devices', daemon=True)
        thread.start()
        while not done.is_set():
            ex.spin_once(timeout_sec=0.05)
        thread.join()
        a, s = split_latencies(lat)
        ba, bs = split_latencies(bus_lat)
        return {'executor': executor, 'period_s': period, 'switch_interval_s': sys.getswitchinterval(),
                'bus_ms': latency_stats(ba), 'bus_with_guidance_step_ms': latency_stats(bs),
                'all_ms': latency_stats(a), 'with_guidance_step_ms': latency_stats(s),
                'answered': int(len(a)), 'sent': samples, 'budget_p99_ms': 5.0,
                'within_budget': bool(len(ba) and np.percentile(ba, 99) <= 5.0)}
    finally:
        sys.setswitchinterval(old_switch)
        if emu is not None:
            emu.stop()
        if ex is not None:
            ex.shutdown()
        for node in nodes:
            node.destroy_node()
        dev_bus.shutdown()
        rclpy.try_shutdown(context=ctx)
