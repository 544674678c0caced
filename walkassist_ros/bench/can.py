"""Benchmarks of the CAN layer: encode/decode cost per frame, round trips, feedback frame to torque frame."""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from typing import Any

import can
import numpy as np
import rclpy
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter

from walkassist_ros.bench.paced import latency_stats, split_latencies
from walkassist_ros.can.driver import DriverConfig, WalkerBus
from walkassist_ros.can.emulator import Command, WalkerEmulator
from walkassist_ros.can.load import bus_load, cia402_bus_load
from walkassist_ros.can.protocol import (
    DRIVE_LEFT,
    DRIVE_RIGHT,
    DRIVES,
    CounterCheck,
    FrameSpec,
    Protocol,
)
from walkassist_ros.control.params import Config, load_config
from walkassist_ros.nodes.force_sensor import ForceSensor
from walkassist_ros.nodes.mpc_controller import MpcController
from walkassist_ros.nodes.planner import Planner
from walkassist_ros.nodes.slope_sensor import SlopeSensor
from walkassist_ros.nodes.spin import make_executor, parameters_of
from walkassist_ros.session.can_graph import can_bus_parameters, unique_channel
from walkassist_ros.session.graph import wait_for_route
from walkassist_ros.sim.walk import SCENARIOS
from walkassist_ros.stats import summary


class _TorqueWatch:
    """One tick's torque frames: when both drives' frames were in (perf_counter [s]), the later bus stamp [s]."""

    def __init__(self) -> None:
        """No tick yet."""
        self.lock = threading.Lock()
        self.got = threading.Event()
        self.t_cmd = 0.0
        self.t_bus = 0.0
        self._answered: set[str] = set()
        self._frame_times: dict[str, float] = {}

    def reset(self) -> None:
        """A new tick: no frame of it seen yet."""
        with self.lock:
            self._answered.clear()
            self.got.clear()

    def on_command(self, cmd: Command) -> None:
        """The emulator's receive thread holds a torque frame of ``cmd.device``."""
        with self.lock:
            self._answered.add(cmd.device)
            self._frame_times[cmd.device] = cmd.frame_time
            if all(d in self._answered for d in DRIVES) and not self.got.is_set():
                self.t_cmd = time.perf_counter()
                self.t_bus = max(self._frame_times[d] for d in DRIVES)
                self.got.set()


def _add_can_nodes(nodes: list[Node], ctx: rclpy.Context, config: Config, channel: str) -> Any:
    """Append wheel_drives, force_sensor, slope_sensor (on the virtual bus ``channel``), mpc_controller, planner.

    The S-shaped route; returns the controller. ``nodes`` holds every node made, also if one fails.
    """
    from walkassist_ros.nodes.wheel_drives import WheelDrives

    sc = SCENARIOS['s_shape']
    bus_params = can_bus_parameters('virtual', channel)
    nodes.append(WheelDrives(context=ctx, parameter_overrides=[
        *bus_params, Parameter('torque_limit', value=float(config.guidance.torque_limit))]))
    nodes.append(ForceSensor(context=ctx, parameter_overrides=bus_params))
    nodes.append(SlopeSensor(context=ctx, parameter_overrides=bus_params))
    controller = MpcController(context=ctx, parameter_overrides=parameters_of(
        config, initial_pose__x=sc.start.x, initial_pose__y=sc.start.y, initial_pose__theta=sc.start.theta,
        pose_file=''))
    nodes.append(controller)
    nodes.append(Planner(context=ctx, parameter_overrides=parameters_of(
        config, goal__enabled=True, goal__x=sc.goal.x, goal__y=sc.goal.y, goal__theta=sc.goal.theta,
        start__from_odom=False, start__x=sc.start.x, start__y=sc.start.y, start__theta=sc.start.theta)))
    return controller


def _play(emu: WalkerEmulator, watch: _TorqueWatch, controller: Any, samples: int, period: float, w: float,
          angle: list[float]) -> tuple[list[tuple[float, bool]], list[tuple[float, bool]]]:
    """The devices: one exchange per ``period`` s of wall time; end-to-end and bus latencies [ms], with stepped."""
    lat: list[tuple[float, bool]] = []
    bus_lat: list[tuple[float, bool]] = []
    steps = -math.inf  # the controller's next slot: a sample that starts a step moves it on
    t_next = time.perf_counter() + 0.3
    for k in range(samples + 20):
        while (d := t_next - time.perf_counter()) > 0:
            time.sleep(min(d, 0.001))
        t_next += period
        angle[0] += w * period
        watch.reset()
        t0 = time.perf_counter()
        emu.tick(time.monotonic())
        if watch.got.wait(period * 0.9) and k >= 20:  # the first 20: warm-up (the drivers' startup back-off)
            before, steps = steps, controller._next_step  # noqa: SLF001
            stepped = before != steps
            lat.append(((watch.t_cmd - t0) * 1e3, stepped))
            fed = max(emu.sent_at[(d, 'feedback')] for d in DRIVES)
            bus_lat.append(((watch.t_bus - fed) * 1e3, stepped))
    return lat, bus_lat


def bench_can_latency(samples: int = 1000, executor: str = 'events', config: Config | None = None,
                      period: float = 0.01, switch_interval: float | None = None) -> dict[str, Any]:
    """Latency [ms] from a drive feedback frame to the torque frames it causes, through the ROS nodes.

    One process, wall-clock time: a bench thread plays the walker's devices
    (:class:`WalkerEmulator` on a virtual bus: both drives' feedback at 0.3 m/s, heartbeats,
    force 10 N, slope sensor level) every ``period`` s; wheel_drives (source can) publishes
    wheel_states from the feedback pair, mpc_controller (with the planner's S-shaped route,
    force_sensor and slope_sensor on the same bus) answers with wheel_torque_cmd, wheel_drives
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
    old_switch = sys.getswitchinterval()
    if switch_interval is not None:
        sys.setswitchinterval(switch_interval)
    config = config or load_config()
    channel = unique_channel('bench')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    nodes: list[Node] = []
    ex: Executor | None = None
    dev_bus = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    emu: WalkerEmulator | None = None
    try:
        controller = _add_can_nodes(nodes, ctx, config, channel)
        ex = make_executor(executor, ctx)
        for node in nodes:
            ex.add_node(node)
        wait_for_route(controller, ex)
        w = 0.3 / config.robot.wheel_radius
        angle = [0.0]
        watch = _TorqueWatch()
        emu = WalkerEmulator(dev_bus, Protocol.load(), wheels=lambda: ((angle[0], w), (angle[0], w)),
                             force=lambda: 10.0, specific_force=lambda: (0.0, 0.0, config.robot.gravity),
                             on_command=watch.on_command)
        devices = emu
        played: list[tuple[list[tuple[float, bool]], list[tuple[float, bool]]]] = []
        thread = threading.Thread(target=lambda: played.append(_play(devices, watch, controller, samples, period,
                                                                     w, angle)), name='bench devices', daemon=True)
        thread.start()
        while thread.is_alive():
            ex.spin_once(timeout_sec=0.05)
        thread.join()
        if not played:
            msg = 'the bench devices thread failed (its traceback is above)'
            raise RuntimeError(msg)
        lat, bus_lat = played[0]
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


def _sample_values(p: Protocol, spec: FrameSpec) -> dict[str, float]:
    """Mid-range values for every signal except counter and checksum."""
    out = {}
    for s in spec.signals:
        if s in (spec.counter, spec.checksum):
            continue
        lo, hi = spec.ranges.get(s, (0.0, 0.0))
        sig = spec.message.get_signal_by_name(s)
        v = lo + 0.37 * (hi - lo)
        out[s] = round(v) if sig.scale == 1 and not sig.is_float else v
    return out


def _stats_us(samples: list[float]) -> dict[str, float]:
    s = summary(samples, 1e6)
    return {'median_us': s['p50'], 'p99_us': s['p99'], 'mean_us': s['mean']}


def _latency(p: Protocol, n: int) -> dict[str, Any]:
    """Feedback frame sent -> driver update callback -> torque command -> the drive receives it (virtual bus)."""
    import threading

    channel = f'bench-{time.monotonic_ns()}'
    a = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    b = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    got = threading.Event()
    sent_at: list[float] = [0.0]
    lat: list[float] = []

    def on_update(device: str, reading: Any) -> None:
        if device == DRIVE_RIGHT:
            drv.send_torque(-0.1 * reading.velocity, 0.0)

    def on_command(cmd: Any) -> None:
        if cmd.device == DRIVE_RIGHT:
            lat.append(time.perf_counter() - sent_at[0])
            got.set()

    emu = WalkerEmulator(b, p, wheels=lambda: ((0.0, 1.0), (0.0, 1.0)), force=lambda: 0.0,
                         specific_force=lambda: (0.0, 0.0, 9.81), on_command=on_command,
                         devices=(DRIVE_RIGHT, DRIVE_LEFT))
    drv = WalkerBus(a, p, DriverConfig(monitor_period=None, devices=(DRIVE_RIGHT, DRIVE_LEFT)),
                    on_update=on_update)
    fb = next(tx for tx in emu._tx if tx.device == DRIVE_RIGHT and tx.role == 'feedback')
    try:
        for _ in range(n):
            got.clear()
            msg = emu._frame(fb, time.monotonic(), ((0.0, 1.0), (0.0, 1.0)))
            sent_at[0] = time.perf_counter()
            b.send(msg)
            got.wait(0.5)
    finally:
        drv.stop()
        emu.stop()
        a.shutdown()
        b.shutdown()
    out: dict[str, Any] = {'samples': len(lat), 'lost': n - len(lat)}
    if lat:
        s = summary(lat, 1e3)
        out.update({'median_ms': s['p50'], 'p99_ms': s['p99'], 'max_ms': s['max']})
    return out


def bench_can(repeat: int = 2000, latency_samples: int = 300, protocol: Protocol | None = None) -> dict[str, Any]:
    """Bus load, encode/decode cost per frame (counter and checksum included) and the feedback-to-torque latency.

    JSON-able. ``repeat`` encodes and decodes per frame; ``latency_samples``
    round trips (0: skip) on a virtual bus in this process.
    """
    p = protocol or Protocol.load()
    per_frame = {}
    enc_all: list[float] = []
    dec_all: list[float] = []
    for spec in p.frames:
        values = _sample_values(p, spec)
        enc: list[float] = []
        dec: list[float] = []
        check = CounterCheck()
        for i in range(repeat):
            t0 = time.perf_counter()
            msg = p.encode(spec, values, i)
            t1 = time.perf_counter()
            check.check(p.decode(msg))
            t2 = time.perf_counter()
            enc.append(t1 - t0)
            dec.append(t2 - t1)
        enc_all += enc
        dec_all += dec
        per_frame[spec.name] = {'encode': _stats_us(enc), 'decode': _stats_us(dec)}
    load = bus_load(p)
    out: dict[str, Any] = {
        'bus_load': {'bitrate': load['bitrate'], 'bit_per_s': load['bit_per_s'], 'load': load['load'],
                     'limit': load['limit'], 'within_limit': load['within_limit']},
        'encode_us': _stats_us(enc_all), 'decode_us': _stats_us(dec_all),
        'per_frame': per_frame, 'repeat': repeat,
        'python': sys.version.split()[0],
    }
    if latency_samples > 0:
        out['feedback_to_torque'] = _latency(p, latency_samples)
    for v in out['encode_us'].values():
        assert math.isfinite(v)
    return out


def bench_cia402(seconds: float = 3.0) -> dict[str, Any]:
    """The CiA 402 bus load at the default rates, and the master against the emulated drives on a virtual bus.

    Measured on the wall clock in this process (a sniffing bus stamps every frame): the
    bring-up time (master start to both drives in Operation Enabled), the SYNC period and
    the time from a SYNC to both drives' TPDO pairs, over ``seconds`` of running with a
    torque command every SYNC; frames per second seen.
    """
    import threading

    from walkassist_ros.can.cia402 import Cia402Master
    from walkassist_ros.can.cia402_emulator import Cia402Emulator

    load = cia402_bus_load()
    channel = f'bench402-{time.monotonic_ns()}'
    buses = [can.Bus(interface='virtual', channel=channel, ignore_config=True) for _ in range(3)]
    emu = Cia402Emulator(buses[1], wheels=lambda: ((0.0, 1.0), (0.0, 1.0))).start(0.002)
    seen: list[tuple[float, int]] = []
    stop = threading.Event()

    def sniff() -> None:
        while not stop.is_set():
            msg = buses[2].recv(0.05)
            if msg is not None:
                seen.append((msg.timestamp, msg.arbitration_id))

    sniffer = threading.Thread(target=sniff, daemon=True)
    sniffer.start()
    t0 = time.monotonic()
    master = Cia402Master(buses[0])
    bring_up = math.nan
    try:
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not master.operation_enabled():
            master.send_torque(0.1, 0.1)
            time.sleep(0.01)
        if master.operation_enabled():
            bring_up = time.monotonic() - t0
        seen.clear()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            master.send_torque(0.1, 0.1)
            time.sleep(0.01)
    finally:
        master.stop()
        emu.stop()
        stop.set()
        sniffer.join(1.0)
        for b in buses:
            b.shutdown()
    syncs = [t for t, i in seen if i == 0x080]
    tpdo_ids = {0x181, 0x182, 0x281, 0x282}
    lat = []
    for t_sync, t_next in zip(syncs, [*syncs[1:], math.inf]):
        got = [t for t, i in seen if i in tpdo_ids and t_sync <= t < t_next]
        if len(got) == len(tpdo_ids):
            lat.append(max(got) - t_sync)
    periods = [b - a for a, b in zip(syncs, syncs[1:])]
    out: dict[str, Any] = {
        'bus_load': {k: load[k] for k in ('bitrate', 'bit_per_s', 'load', 'frames_per_s', 'limit', 'within_limit')},
        'frames': load['frames'], 'bring_up_s': bring_up, 'seconds': seconds,
        'frames_per_s_seen': len(seen) / seconds if seconds > 0 else math.nan}
    if periods:
        s = summary(periods, 1e3)
        out['sync_period_ms'] = {'median': s['p50'], 'p99': s['p99']}
    if lat:
        s = summary(lat, 1e3)
        out['sync_to_tpdos_ms'] = {'median': s['p50'], 'p99': s['p99'], 'samples': s['count']}
    return out
