"""The whole node graph in one process: planner, mpc_controller and mock_hardware at topic level.

:func:`run_graph` builds a private rclpy Context, the three nodes and a monitor on one
executor, runs a scenario of ``walkassist_ros.sim.walk`` (the paper's S-shaped run by
default) on simulated time (the mock publishes /clock and steps in lock-step with the
torque commands) or at wall-clock pace, and returns the figures that ``walkassist sim``
prints: goal reached, final error, mean speed, max turn rate, user energy, duration, plus
the wall time and the real-time factor. ``walkassist walk`` prints them as a table.

The figures come from the mock's true state (its per-tick ``history``: stamp, pose,
speeds, user force), interpolated at the guidance's planned arrival time (from
``guidance_status``), as ``run_walk`` measures at its arrival; the user's energy is the
integral of F v dt over the ticks, the brakes-only energy adds m g (z_end - z_start).
The controller's odometry error at the arrival is reported beside them.

:func:`bench_latency` measures the latency from a wheel_states message to the
wheel_torque_cmd it causes (one process, the controller on its executor), also for the
samples that run a guidance step; :func:`bench_graph` the graph's real-time factor.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.parameter import Parameter

from walkassist_ros.control.params import DEFAULT_CONFIG, Config, Mode, load_config
from walkassist_ros.control.path import StaticPath
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import quaternion_yaw, to_sec
from walkassist_ros.nodes.mpc_controller import MpcController
from walkassist_ros.nodes.planner import Planner
from walkassist_ros.nodes.recorder import DEFAULT_TOPICS, Recorder
from walkassist_ros.nodes.spin import make_executor, parameters_of
from walkassist_ros.session.can_graph import build_can_hardware
from walkassist_ros.sim.walk import PAPER, SCENARIOS, STALL_HOLD, Scenario
from walkassist_ros.sim.walker import HISTORY_COLUMNS

__all__ = ['GraphResult', 'run_graph', 'wait_for_route']


@dataclass
class GraphResult:
    """Figures of a graph run, SI units (m, rad, s, J); like ``SimResult.summary()`` plus timing."""

    scenario: str
    mode: str
    path: StaticPath | None
    goal_reached: bool
    final_error: dict[str, float]
    duration: float
    path_length: float
    mean_speed: float
    max_turn_rate: float
    user_energy: float
    user_energy_brakes_only: float
    gravity_energy: float
    wall_time: float
    real_time_factor: float
    guidance_steps: int
    message: str
    real_time: bool = False
    odom_error: dict[str, float] = field(default_factory=dict)
    diagnostics: list[tuple[str, int, str]] = field(default_factory=list, repr=False)
    #: The mock's history (columns HISTORY_COLUMNS) and the odometry (t, x, y, theta), for plots and tests.
    history: np.ndarray | None = field(default=None, repr=False)
    odometry: np.ndarray | None = field(default=None, repr=False)
    #: The bag directory the session was recorded to (None: not recorded).
    bag: str | None = None
    #: 'topics', 'can' or 'cia402' (see run_graph).
    hardware: str = 'topics'
    #: Node time [s] of the progress monitor's first WARN and of its ERROR on guidance_status (None: none).
    progress_warned: float | None = None
    progress_error: float | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures."""
        return {
            'scenario': self.scenario, 'mode': self.mode,
            'waypoints': [[w.x, w.y, w.theta] for w in self.path.waypoints] if self.path else [],
            'goal_reached': self.goal_reached, 'final_error': self.final_error, 'duration': self.duration,
            'path_length': self.path_length, 'mean_speed': self.mean_speed, 'max_turn_rate': self.max_turn_rate,
            'user_energy': self.user_energy, 'user_energy_brakes_only': self.user_energy_brakes_only,
            'm_g_dz': self.gravity_energy, 'wall_time': self.wall_time, 'real_time_factor': self.real_time_factor,
            'guidance_steps': self.guidance_steps, 'odom_error': self.odom_error, 'real_time': self.real_time,
            'message': self.message, 'bag': self.bag, 'hardware': self.hardware,
            'progress': {'warned_at': self.progress_warned, 'error_at': self.progress_error},
        }


class _Monitor(Node):
    """Records the guidance status, the odometry and the diagnostics of the graph."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('graph_monitor', **kwargs)
        self.odom: list[tuple[float, float, float, float]] = []
        self.arrival: float | None = None
        self.goal_reached = False
        self.steps = 0
        self.diag: dict[str, tuple[int, str]] = {}
        #: The progress monitor on guidance_status: node time [s] of its first WARN, and its ERROR
        #: (message, node time [s], no progress since [s]), or None.
        self.progress_warned: float | None = None
        self.progress_error: tuple[str, float, float] | None = None
        #: Called after each guidance status is taken in (the graph runner's stop check), or None.
        self.on_status: Callable[[], None] | None = None
        self.create_subscription(DiagnosticStatus, topics.GUIDANCE_STATUS, self._on_status, topics.CONTROL_QOS)
        self.create_subscription(Odometry, topics.ODOM, self._on_odom, topics.CONTROL_QOS)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, 50)

    def _on_status(self, msg: DiagnosticStatus) -> None:
        kv = {k.key: k.value for k in msg.values}
        self.steps += 1
        arrival = float(kv.get('arrival_time', 'nan'))
        if math.isfinite(arrival):
            self.arrival = arrival
        if kv.get('goal_reached') == 'True':
            self.goal_reached = True
        level = msg.level[0] if isinstance(msg.level, (bytes, bytearray)) else int(msg.level)
        if kv.get('progress', 'ok') != 'ok':
            t = float(kv.get('t', 'nan'))
            if level >= DiagnosticStatus.WARN[0] and self.progress_warned is None:
                self.progress_warned = t
            if level >= DiagnosticStatus.ERROR[0] and self.progress_error is None:
                self.progress_error = (msg.message, t, float(kv.get('progress_since', 'nan')))
        if self.on_status is not None:
            self.on_status()

    def _on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        self.odom.append((to_sec(msg.header.stamp), p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w)))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.diag[st.name] = (level, st.message)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _interp(rows: np.ndarray, t: float, col: int) -> float:
    return float(np.interp(t, rows[:, 0], rows[:, col]))


def run_graph(scenario: str | Scenario = 's_shape', config: Config | None = None, *, real_time: bool = False,
              mode: Mode | str | None = None, executor: str = 'single', timeout: float = 300.0,
              mock_overrides: Sequence[Parameter] = (), rate: float = 200.0,
              until: float | None = None, record: str | os.PathLike[str] | None = None,
              record_overwrite: bool = False, controller_overrides: Sequence[Parameter] = (),
              hardware: str = 'topics', channel: str | None = None) -> GraphResult:
    """Run ``scenario`` through planner, mpc_controller and mock_hardware in one process; return the figures.

    ``config`` defaults to ``config/walkassist.yaml``; ``mode`` overrides its mode. On simulated
    time unless ``real_time``. ``timeout`` [s] of wall time bounds the run. The run ends at the
    planned arrival at the goal, or at walk time ``until`` [s] if given (fault scenarios);
    ``mock_overrides`` are extra mock parameters (user force model, faults),
    ``controller_overrides`` extra mpc_controller parameters. A walk that the progress monitor
    stops (ERROR on guidance_status) ends STALL_HOLD s after it, goal not reached, with the
    monitor's message and times (node time, s). With ``record`` a recorder node,
    started first, writes the session (every walker topic, /diagnostics and /parameter_events,
    so that a replay finds the controller's parameters) to that bag directory; its path is the
    result's ``bag``. ``hardware``: 'topics' (the mock stands in for the drivers at topic level)
    or 'can' (the real wheel_drives, force_sensor and slope_sensor nodes against the mock on a
    python-can virtual bus, ``channel`` or a fresh one; lock-step over the bus, slower) or 'cia402'
    (the same with the wheel drives as CANopen CiA 402 drives, wheel_drives their master).
    """
    if hardware not in ('topics', 'can', 'cia402'):
        msg = f"hardware must be 'topics', 'can' or 'cia402', got {hardware!r}"
        raise ValueError(msg)
    from walkassist_ros.nodes.mock_hardware import MockHardware

    sc = SCENARIOS[scenario] if isinstance(scenario, str) else scenario
    config = config or load_config()
    if mode is not None:
        config = config.replace(mode=Mode(mode))
    sim_time = Parameter('use_sim_time', value=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    nodes: list[Node] = []
    ex: Executor | None = None
    recorder = None
    try:
        ex = make_executor(executor, ctx)
        if record is not None:
            recorder = _start_recorder(ctx, ex, record, record_overwrite, executor, sim_time)
            nodes.append(recorder)
        hw = None
        if hardware in ('can', 'cia402'):

            hw = build_can_hardware(ctx, config, sc.start, channel=channel, rate=rate, real_time=real_time,
                                    mock_overrides=mock_overrides, protocol='cia402' if hardware == 'cia402' else 'dbc')
            mock = hw.mock
        else:
            mock = MockHardware(context=ctx, parameter_overrides=[
                *parameters_of(config, start__x=sc.start.x, start__y=sc.start.y, start__theta=sc.start.theta,
                               rate=float(rate), real_time=bool(real_time), history=True),
                *mock_overrides])
        for node in hw.nodes if hw is not None else [mock]:
            nodes.append(node)
            ex.add_node(node)
        controller, planner, monitor = _guidance_nodes(ctx, config, sc, sim_time, controller_overrides)
        for node in (controller, planner, monitor):
            nodes.append(node)
            ex.add_node(node)
        wall0 = time.perf_counter()
        # the route first (the planner plans from the fixed start pose), then the walk starts at t = 0
        wait_for_route(controller, ex)
        if hw is not None:
            _start_can_hardware(ex, hw)
        message = _walk(ex, mock, monitor, wall0, timeout, until)
        wall = time.perf_counter() - wall0
        history = np.asarray(mock.history or [], dtype=float).reshape(-1, len(HISTORY_COLUMNS))
        result = _figures(sc, config, monitor, planner, history, wall, message)
        result.real_time = bool(real_time)
        result.hardware = hardware
        if recorder is not None:
            recorder.close()
            result.bag = str(recorder.path)
        return result
    finally:
        if ex is not None:
            ex.shutdown()
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _guidance_nodes(ctx: rclpy.context.Context, config: Config, sc: Scenario, sim_time: Parameter,
                    controller_overrides: Sequence[Parameter]) -> tuple[Any, Any, Any]:
    """mpc_controller (from the scenario's start), the planner (its goal from the fixed start) and the monitor."""
    controller = MpcController(context=ctx, parameter_overrides=parameters_of(
        config, initial_pose__x=sc.start.x, initial_pose__y=sc.start.y, initial_pose__theta=sc.start.theta,
        odom__decimation=5, async_step=False, pose_file='') + [sim_time, *controller_overrides])
    planner = Planner(context=ctx, parameter_overrides=parameters_of(
        config, goal__enabled=True, goal__x=sc.goal.x, goal__y=sc.goal.y, goal__theta=sc.goal.theta,
        start__from_odom=False, start__x=sc.start.x, start__y=sc.start.y, start__theta=sc.start.theta)
        + [sim_time])
    # the monitor reads times from the messages only: off /clock (one delivery less per tick)
    return controller, planner, _Monitor(context=ctx)


def _start_recorder(ctx: rclpy.context.Context, ex: Executor, record: str | os.PathLike[str], overwrite: bool,
                    executor: str, sim_time: Parameter) -> Any:
    """The recorder, on ``ex``, recording once it sees /parameter_events (so a replay finds the parameters)."""
    recorder = Recorder(context=ctx, parameter_overrides=[
        Parameter('output', value=str(record)), Parameter('overwrite', value=bool(overwrite)),
        Parameter('topics', value=list(DEFAULT_TOPICS)), sim_time,
        Parameter('publish_time', value='receive' if executor == 'events' else 'source')])
    ex.add_node(recorder)
    deadline = time.perf_counter() + 10.0
    while '/parameter_events' not in recorder.received and time.perf_counter() < deadline:
        ex.spin_once(timeout_sec=0.05)
    return recorder


def _start_can_hardware(ex: Executor, hw: Any) -> None:
    """Start the mock on the bus once /clock reached every node and (CiA 402) the drives are up."""
    settle = time.perf_counter() + 0.05  # /clock = start_time reaches every node before t_0
    while time.perf_counter() < settle:
        ex.spin_once(timeout_sec=0.01)
    ready_by = time.perf_counter() + 10.0  # CiA 402: the drives brought up (SDO) before t_0
    while not hw.ready() and time.perf_counter() < ready_by:
        ex.spin_once(timeout_sec=0.01)
    hw.start()


def _walk(ex: Executor, mock: Any, monitor: Any, wall0: float, timeout: float, until: float | None) -> str:
    """Spin until the planned arrival, walk time ``until`` [s], the monitor's stop or ``timeout`` [s, wall].

    One ``spin_once`` at a time, the verdict taken after each callback that can change it (the
    mock's ``on_emit``, the monitor's ``on_status`` mark it). Not ``spin_until_future_complete``:
    on the events executor that let the order in which the controller took a tick's messages
    depend on the machine's load (a recording that its replay did not reproduce under load).
    """
    dirty = [True]

    def mark() -> None:
        dirty[0] = True

    mock.on_emit = monitor.on_status = mark
    try:
        while time.perf_counter() - wall0 < timeout:
            ex.spin_once(timeout_sec=0.1)
            if dirty[0]:
                dirty[0] = False
                found = _verdict(mock, monitor, until)
                if found is not None:
                    return found
    finally:
        mock.on_emit = monitor.on_status = None
    return 'timeout'


def _verdict(mock: Any, monitor: Any, until: float | None) -> str | None:
    """Why the walk ends now (planned arrival, walk time ``until`` [s], the monitor's stop), or None."""
    if until is not None:
        if mock.walk_time >= until:
            return f'stopped at walk time {until:.3f} s'
    elif monitor.arrival is not None and mock.sim_time >= monitor.arrival - 1e-9:
        return 'goal reached'
    elif monitor.progress_error is not None and mock.sim_time >= monitor.progress_error[1] + STALL_HOLD:
        text, t_err, since = monitor.progress_error
        warned = monitor.progress_warned if monitor.progress_warned is not None else t_err
        return (f'{text} (no progress since t = {since:.2f} s; progress monitor: WARN at t = '
                f'{warned:.2f} s, ERROR at t = {t_err:.2f} s)')
    return None


def wait_for_route(controller: Any, ex: Executor, timeout: float = 10.0) -> None:
    """Spin until the controller has the planner's route (before the mock starts at t = 0)."""
    deadline = time.perf_counter() + timeout
    while not controller.guidance.route and time.perf_counter() < deadline:
        ex.spin_once(timeout_sec=0.05)
    if not controller.guidance.route:
        msg = f'the controller got no route within {timeout} s'
        raise RuntimeError(msg)


def _figures(sc: Scenario, config: Config, monitor: _Monitor, planner: Any, history: np.ndarray, wall: float,
             message: str) -> GraphResult:
    """The figures of ``run_walk`` from the mock's history (columns HISTORY_COLUMNS), cut at the arrival."""
    robot = config.robot
    goal = sc.goal
    col = {name: k for k, name in enumerate(HISTORY_COLUMNS)}
    t = history[:, col['t']]
    if not len(t):
        msg = 'the mock recorded no history (did the walk start?)'
        raise RuntimeError(msg)
    t0 = float(t[0])
    t_end = monitor.arrival if monitor.arrival is not None else float(t[-1])
    reached = monitor.arrival is not None and t[-1] >= t_end - 1e-9
    keep = t <= t_end + 1e-12
    h = history[keep]
    tt = h[:, col['t']]

    def at(name: str) -> float:
        return float(np.interp(t_end, t, history[:, col[name]]))

    x, y, th = at('x'), at('y'), at('theta')
    err = {'x': x - goal.x, 'y': y - goal.y, 'theta': _wrap(th - goal.theta)}
    speed = np.abs(h[:, col['v']])
    power = h[:, col['F']] * h[:, col['v']]
    path_length = _trapz(speed, tt) + (t_end - tt[-1]) * speed[-1]
    user_work = _trapz(power, tt) + (t_end - tt[-1]) * power[-1]
    terrain = planner.guidance.terrain
    gravity_energy = robot.mass * robot.gravity * (terrain.eval_scalar(y)[0] - terrain.eval_scalar(sc.start.y)[0])
    odom_err: dict[str, float] = {}
    if monitor.odom:
        # the last odometry sample up to the arrival against the true state at its stamp
        o = np.asarray(monitor.odom, dtype=float)
        o = o[o[:, 0] <= t_end + 1e-9] if np.any(o[:, 0] <= t_end + 1e-9) else o[:1]
        t_o, x_o, y_o, th_o = o[-1]
        odom_err = {'t': float(t_o), 'x': float(x_o - np.interp(t_o, t, history[:, col['x']])),
                    'y': float(y_o - np.interp(t_o, t, history[:, col['y']])),
                    'theta': _wrap(float(th_o - np.interp(t_o, t, history[:, col['theta']])))}
    duration = t_end - t0
    active = config.mode is Mode.ACTIVE
    return GraphResult(
        scenario=sc.name, mode=config.mode.value, path=planner.path, goal_reached=bool(reached),
        final_error=err, duration=duration, path_length=path_length,
        mean_speed=path_length / duration if duration > 0 else 0.0,
        max_turn_rate=float(np.max(np.abs(h[:, col['omega']]))),
        user_energy=user_work, user_energy_brakes_only=user_work + gravity_energy if active else user_work,
        gravity_energy=gravity_energy, wall_time=wall,
        real_time_factor=duration / wall if wall > 0 else math.inf,
        guidance_steps=monitor.steps, message=message if reached else f'goal not reached ({message})',
        odom_error=odom_err,
        diagnostics=[(name, lvl, text) for name, (lvl, text) in sorted(monitor.diag.items())],
        history=history, odometry=np.asarray(monitor.odom, dtype=float).reshape(-1, 4),
        progress_warned=monitor.progress_warned,
        progress_error=monitor.progress_error[1] if monitor.progress_error is not None else None,
    )


def _trapz(y: np.ndarray, x: np.ndarray) -> float:
    if len(x) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def default_config_path() -> Path:
    """The package's parameter file."""
    return DEFAULT_CONFIG


def result_table(result: GraphResult, sim: Any = None) -> str:
    """The graph's figures beside ``walkassist sim``'s (a SimResult, optional) and the paper's, as text."""
    paper = PAPER.get(result.scenario, {})
    pe = paper.get('final_error') or (None, None, None)
    se = sim.final_error if sim is not None else {'x': None, 'y': None, 'theta': None}
    err = result.final_error

    def s(name: str) -> Any:
        return getattr(sim, name) if sim is not None else None

    rows = [
        ('waypoints before the goal', len(result.path.waypoints) - 1 if result.path else None,
         len(sim.path.waypoints) - 1 if sim is not None else None, paper.get('waypoints'), ''),
        ('goal reached', result.goal_reached, s('goal_reached'), True, ''),
        ('final error x', abs(err['x']), _abs(se['x']), pe[0], ' m'),
        ('final error y', abs(err['y']), _abs(se['y']), pe[1], ' m'),
        ('final error theta', abs(err['theta']), _abs(se['theta']), pe[2], ' rad'),
        ('duration', result.duration, s('duration'), None, ' s'),
        ('mean speed', result.mean_speed, s('mean_speed'), paper.get('mean_speed'), ' m/s'),
        ('max turn rate', result.max_turn_rate, s('max_turn_rate'), paper.get('max_turn_rate'), ' rad/s'),
        ('user energy', result.user_energy, s('user_energy'),
         paper.get('user_energy') if result.mode == 'active' else paper.get('user_energy_brakes_only'), ' J'),
        ('user energy, brakes only', result.user_energy_brakes_only, s('user_energy_brakes_only'),
         paper.get('user_energy_brakes_only'), ' J'),
        ('odometry error (x, y)',
         math.hypot(result.odom_error.get('x', math.nan), result.odom_error.get('y', math.nan)), None, None, ' m'),
        ('guidance steps', result.guidance_steps, len(sim.outputs) if sim is not None else None, None, ''),
        ('wall time', result.wall_time, None, None, ' s'),
        ('real-time factor', result.real_time_factor, None, None, ''),
    ]
    width = max(len(r[0]) for r in rows)
    vias = {'can': 'the CAN driver and sensor nodes on a virtual bus',
            'cia402': 'the CAN nodes on a virtual bus, the drives CiA 402 over CANopen'}
    via = vias.get(result.hardware, 'topic-level mock')
    lines = [f'walkassist walk: {result.scenario}, {result.mode} mode, node graph ({via}) on '
             f'{"wall-clock" if result.real_time else "simulated"} time: {result.message}',
             f'{"":{width}}  {"graph":>14}  {"walkassist sim":>14}  {"paper":>14}']
    for name, ours, sim_v, theirs, unit in rows:
        lines.append(f'{name:{width}}  {_fmt(ours, unit):>14}  {_fmt(sim_v, unit):>14}  {_fmt(theirs, unit):>14}')
    if result.bag:
        lines.append(f'session recorded to {result.bag} (walkassist bag info / plot / replay)')
    return '\n'.join(lines)


def _abs(v: Any) -> Any:
    return abs(v) if v is not None else None


def _fmt(value: Any, unit: str = '') -> str:
    if value is None:
        return '-'
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            return '-'
        if v != 0 and (abs(v) < 1e-2 or abs(v) >= 1e4):
            return f'{v:.2e}{unit}'
        return f'{v:.3f}{unit}'
    return f'{value}{unit}'
