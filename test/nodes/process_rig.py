"""A rig that runs the walker's graph as separate processes, as ``ros2 run`` would, and watches it.

Each node is its own process::

    python -m walkassist_ros.nodes.<node> --ros-args --params-file config/walkassist.yaml -p name:=value ...

mock_hardware owns /clock (``use_sim_clock``, ``lock_step``) and publishes ``ground_truth``;
planner and mpc_controller run with ``use_sim_time: true``. The scenario (start pose, goal)
comes from :data:`walkassist_ros.sim.walk.SCENARIOS`. The children get
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, the test's ``ROS_DOMAIN_ID`` and a ``ROS_LOG_DIR``
under ``tmp_path``; their output goes to ``tmp_path/<node>.<n>.log`` (n: the n-th start),
printed when the block fails. The test side is an rclpy node in a private Context, spun in
the caller's thread only by the rig's own calls (``wait_for``, ``spin``, ``set_param``).

API::

    with ProcessGraph(tmp_path, params={...}, node_params={'mpc_controller': {...}}) as g:
        g.wait_for(lambda: g.goal_reached, timeout=60.0, what='goal reached')  # spins; AssertionError
        g.spin(0.5)                                          # spin for a while (wall s)
        g.publish(topic, msg)                                 # inject (publisher made on first use,
                                                              # the topic's QoS)
        pub = g.publisher(topic, msg_type)                    # for callbacks that inject
        rx = g.subscribe(topic, msg_type, callback=None)      # -> list of (rig clock s, msg)
        g.set_param('mpc_controller', name, value)            # -> SetParametersResult, via the service
        g.kill('mpc_controller'); g.start('mpc_controller', {'name': value})   # SIGKILL / (re)start
        g.stop(node); g.alive(node); g.now()                  # SIGINT then SIGKILL; running?; rig clock s

Recorded on the way (lists grow while the rig spins): ``status`` (guidance_status key-values,
dicts of str), ``diagnostics`` ((name, level, message, key-values) per status received),
``truth`` (ground_truth as :class:`Truth`), ``torques`` (wheel_torque_cmd messages),
``odom`` ((t, x, y, theta)); ``diag(name)`` gives the latest status of that name,
``goal_reached`` whether any guidance status said so, ``truth_at(t)`` the ground truth
interpolated at stamp t.

Parameters: ``params`` go to every node (a node ignores those it does not declare),
``node_params[node]`` to one, both after the scenario's and the rig's defaults, and
``start(node, extra)`` adds ``extra`` for that start. Values are written as YAML
(bool, int, float, str, list). ``sim_time=False`` runs everything on the wall clock (the
mock without /clock, the others without use_sim_time, the rig too).

Start order: mpc_controller and mock_hardware (``autostart: false``) at once; planner when the
controller's /diagnostics reach the rig; when the controller reports its route (status
'route' OK) the rig sets the mock's ``autostart`` to true through its parameter service, so
the walk starts with the route in place (without planner or controller the mock starts at
once). A node that exits on its own fails the next wait.
Teardown (always): SIGINT to every child, bounded waits, SIGKILL to what is left.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import now_sec, quaternion_yaw, to_sec
from walkassist_ros.nodes.diagnostics import DIAGNOSTICS_QOS
from walkassist_ros.sim.walk import SCENARIOS

__all__ = ['CONFIG', 'NODES', 'ProcessGraph', 'Truth']

ROOT = Path(__file__).resolve().parents[2]
#: The package's parameter file, given to every node.
CONFIG = ROOT / 'config' / 'walkassist.yaml'
#: The nodes of the graph, in start order.
NODES = ('mpc_controller', 'planner', 'mock_hardware')
#: Wall seconds a child gets after SIGINT (and after SIGKILL) before the rig moves on.
_STOP_WAIT = 5.0
#: QoS of the topics that do not use CONTROL_QOS.
_QOS = {topics.GOAL_POSE: topics.LATCHED_QOS, topics.WAYPOINTS: topics.LATCHED_QOS,
        topics.DIAGNOSTICS: DIAGNOSTICS_QOS}


@dataclass(frozen=True)
class Truth:
    """One ground_truth sample: stamp [s], pose x, y [m], heading theta [rad], speeds v [m/s], omega [rad/s]."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float


def _yaml(value: Any) -> str:
    """A parameter value as the YAML that ``-p name:=value`` parses."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_yaml(v) for v in value) + ']'
    msg = f'cannot write parameter value {value!r} as YAML'
    raise TypeError(msg)


class ProcessGraph:
    """The graph as separate processes plus a watching node in this process; see the module docstring."""

    def __init__(self, tmp_path: Path, params: Mapping[str, Any] | None = None, *,
                 node_params: Mapping[str, Mapping[str, Any]] | None = None, nodes: Sequence[str] = NODES,
                 scenario: str = 's_shape', sim_time: bool = True, log_level: str = 'info') -> None:
        """Describe the graph (nothing starts before ``__enter__``)."""
        unknown = set(nodes) - set(NODES) | set(node_params or {}) - set(NODES)
        if unknown:
            msg = f'unknown nodes {sorted(unknown)}: the rig runs {", ".join(NODES)}'
            raise ValueError(msg)
        self.dir = Path(tmp_path)
        self.nodes = tuple(n for n in NODES if n in nodes)
        self.sim_time = sim_time
        self.log_level = log_level
        sc = SCENARIOS[scenario]
        self.scenario = sc
        start = {'start.x': sc.start.x, 'start.y': sc.start.y, 'start.theta': sc.start.theta}
        base: dict[str, dict[str, Any]] = {
            'mock_hardware': {**start, 'use_sim_clock': sim_time, 'lock_step': True, 'ground_truth': True},
            'planner': {'use_sim_time': sim_time, 'goal.enabled': True, 'goal.x': sc.goal.x, 'goal.y': sc.goal.y,
                        'goal.theta': sc.goal.theta, 'start.from_odom': False, **start},
            'mpc_controller': {'use_sim_time': sim_time, 'initial_pose.x': sc.start.x,
                               'initial_pose.y': sc.start.y, 'initial_pose.theta': sc.start.theta},
        }
        self.params = {n: {**base[n], **dict(params or {}), **dict((node_params or {}).get(n, {}))} for n in NODES}
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        #: Per node, each start's log file and process.
        self.logs: dict[str, list[Path]] = {n: [] for n in NODES}
        self._runs: dict[str, list[subprocess.Popen[bytes]]] = {n: [] for n in NODES}
        self._stopped: set[str] = set()
        self.env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                        ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', '0'), ROS_LOG_DIR=str(self.dir / 'ros_log'),
                        ROS_HOME=str(self.dir / 'ros_home'),
                        PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0',
                        PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get('PYTHONPATH')])]))
        self.status: list[dict[str, str]] = []
        self.diagnostics: list[tuple[str, int, str, dict[str, str]]] = []
        self.truth: list[Truth] = []
        self.torques: list[JointState] = []
        self.odom: list[tuple[float, float, float, float]] = []
        self._latest: dict[str, tuple[int, str, dict[str, str]]] = {}
        self._pubs: dict[str, Publisher] = {}
        self.ctx: Context | None = None
        self.node: Node | None = None
        self.ex: SingleThreadedExecutor | None = None

    # -- lifetime --------------------------------------------------------------------------------
    def __enter__(self) -> ProcessGraph:
        """Start the rig's node, then the graph in order (see the module docstring)."""
        try:
            self._open()
            routed = 'planner' in self.nodes and 'mpc_controller' in self.nodes
            if 'mock_hardware' in self.nodes:
                self.start('mock_hardware', {'autostart': False} if routed else None)
            if 'mpc_controller' in self.nodes:
                self.start('mpc_controller')
            if routed:
                self.wait_for(lambda: self._diag_sub.get_publisher_count() >= 2, 30.0,
                              "the controller's and the mock's /diagnostics to reach the rig")
                self.spin(0.2)
            if 'planner' in self.nodes:
                self.start('planner')
            if routed:
                self.wait_for(lambda: (self.diag('mpc_controller: route') or (1,))[0] == 0, 30.0,
                              'the controller to get the route (its route status OK)')
                if 'mock_hardware' in self.nodes:
                    result = self.set_param('mock_hardware', 'autostart', True)
                    assert result.successful, result.reason
        except BaseException:
            self.__exit__(*sys.exc_info())
            raise
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Stop every child (SIGINT, then SIGKILL), print the logs on failure, close the rig's node."""
        try:
            self._stop_all()
        finally:
            if exc is not None:
                print(self.log_text())  # noqa: T201 - pytest shows it with the failure
            if self.ex is not None:
                self.ex.shutdown()
            if self.node is not None:
                self.node.destroy_node()
            if self.ctx is not None:
                rclpy.try_shutdown(context=self.ctx)

    def _open(self) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=int(self.env['ROS_DOMAIN_ID']))
        self.node = Node('process_rig', context=self.ctx,
                         parameter_overrides=[Parameter('use_sim_time', value=self.sim_time)])
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        n = self.node
        n.create_subscription(DiagnosticStatus, topics.GUIDANCE_STATUS,
                              lambda m: self.status.append({k.key: k.value for k in m.values}), topics.CONTROL_QOS)
        self._diag_sub = n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag, DIAGNOSTICS_QOS)
        n.create_subscription(Odometry, topics.GROUND_TRUTH, self._on_truth, topics.CONTROL_QOS)
        n.create_subscription(JointState, topics.WHEEL_TORQUE_CMD, self.torques.append, topics.CONTROL_QOS)
        n.create_subscription(Odometry, topics.ODOM, self._on_odom, topics.CONTROL_QOS)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            values = {k.key: k.value for k in st.values}
            self.diagnostics.append((st.name, level, st.message, values))
            self._latest[st.name] = (level, st.message, values)

    def _on_truth(self, msg: Odometry) -> None:
        p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
        self.truth.append(Truth(to_sec(msg.header.stamp), p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w),
                                tw.linear.x, tw.angular.z))

    def _on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        self.odom.append((to_sec(msg.header.stamp), p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w)))

    # -- processes -------------------------------------------------------------------------------
    def command(self, node: str, extra: Mapping[str, Any] | None = None) -> list[str]:
        """The command line that starts ``node`` (``python -m``, the parameter file, ``-p`` overrides)."""
        args = [sys.executable, '-m', f'walkassist_ros.nodes.{node}', '--ros-args', '--params-file', str(CONFIG),
                '--log-level', self.log_level]
        for name, value in {**self.params[node], **dict(extra or {})}.items():
            args += ['-p', f'{name}:={_yaml(value)}']
        return args

    def start(self, node: str, extra: Mapping[str, Any] | None = None) -> None:
        """Start ``node`` (again, after kill or stop) with its parameters plus ``extra``."""
        if node not in NODES:
            msg = f'unknown node {node!r}: the rig runs {", ".join(NODES)}'
            raise ValueError(msg)
        if self.alive(node):
            msg = f'{node} is running: kill or stop it first'
            raise RuntimeError(msg)
        log = self.dir / f'{node}.{len(self.logs[node])}.log'
        self.logs[node].append(log)
        with log.open('wb') as out:
            self.procs[node] = subprocess.Popen(self.command(node, extra), stdout=out, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL, env=self.env, cwd=self.dir)
        self._runs[node].append(self.procs[node])
        self._stopped.discard(node)

    def alive(self, node: str) -> bool:
        """Whether ``node``'s process runs."""
        proc = self.procs.get(node)
        return proc is not None and proc.poll() is None

    def kill(self, node: str) -> None:
        """SIGKILL ``node`` (no clean shutdown) and reap it."""
        proc = self.procs.get(node)
        self._stopped.add(node)
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(_STOP_WAIT)

    def stop(self, node: str) -> None:
        """SIGINT ``node`` (a clean rclpy shutdown), SIGKILL if it is still there after a bounded wait."""
        self._stopped.add(node)
        proc = self.procs.get(node)
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(_STOP_WAIT)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(_STOP_WAIT)

    def _stop_all(self) -> None:
        running = [(n, p) for n, p in self.procs.items() if p.poll() is None]
        self._stopped.update(self.procs)
        for _, proc in running:
            proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + _STOP_WAIT
        for _, proc in running:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
        for _, proc in running:
            try:
                proc.wait(_STOP_WAIT)
            except subprocess.TimeoutExpired:  # pragma: no cover - a child that survives SIGKILL
                pass

    def log_text(self, tail: int = 60) -> str:
        """The last ``tail`` lines of every child's logs, with its exit code."""
        parts = []
        for node, files in self.logs.items():
            for path, proc in zip(files, self._runs[node]):
                lines = path.read_text(errors='replace').splitlines() if path.exists() else []
                parts.append(f'----- {path.name} (exit code {proc.poll()}) -----')
                parts += lines[-tail:]
        return '\n'.join(parts)

    def _check_children(self) -> None:
        for node, proc in self.procs.items():
            if node not in self._stopped and proc.poll() is not None:
                msg = f'{node} exited with code {proc.returncode} (its log is printed below)'
                raise AssertionError(msg)

    # -- spinning --------------------------------------------------------------------------------
    def spin(self, seconds: float) -> None:
        """Spin the rig's node for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            assert self.ex is not None
            self.ex.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
        self._check_children()

    def wait_for(self, done: Callable[[], bool], timeout: float, what: str = 'the condition') -> None:
        """Spin until ``done()``; AssertionError (with the children's logs) after ``timeout`` wall s or a crash."""
        assert self.ex is not None
        end = time.monotonic() + timeout
        while not done():
            self._check_children()
            if time.monotonic() > end:
                msg = f'timed out after {timeout} s waiting for {what} (the logs are printed below)'
                raise AssertionError(msg)
            self.ex.spin_once(timeout_sec=0.02)

    def now(self) -> float:
        """The rig node's clock [s] (sim time from /clock when ``sim_time``)."""
        assert self.node is not None
        return now_sec(self.node)

    # -- injecting -------------------------------------------------------------------------------
    def publisher(self, topic: str, msg_type: Any, qos: QoSProfile | None = None,
                  wait: float = 10.0) -> Publisher:
        """The rig's publisher on ``topic`` (made on first use; waits up to ``wait`` s for a subscriber).

        ``qos`` defaults to the topic's own (nodes/topics.py: latched for goal_pose and waypoints,
        CONTROL_QOS for the rest).
        """
        assert self.node is not None
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self.node.create_publisher(msg_type, topic, qos or _QOS.get(topic, topics.CONTROL_QOS))
            self._pubs[topic] = pub
            self.wait_for(lambda: pub.get_subscription_count() >= 1, wait, f'a subscriber of {topic}')
        return pub

    def publish(self, topic: str, msg: Any, qos: QoSProfile | None = None) -> None:
        """Publish ``msg`` on ``topic`` from the rig."""
        self.publisher(topic, type(msg), qos).publish(msg)

    def subscribe(self, topic: str, msg_type: Any, callback: Callable[[float, Any], None] | None = None,
                  qos: QoSProfile | None = None) -> list[tuple[float, Any]]:
        """Record ``topic`` as (rig clock at receipt [s], msg); ``callback(t, msg)`` runs on each too."""
        assert self.node is not None
        received: list[tuple[float, Any]] = []

        def on_msg(msg: Any) -> None:
            t = self.now()
            received.append((t, msg))
            if callback is not None:
                callback(t, msg)

        self.node.create_subscription(msg_type, topic, on_msg, qos or _QOS.get(topic, topics.CONTROL_QOS))
        return received

    def set_param(self, node: str, name: str, value: Any, timeout: float = 10.0) -> SetParametersResult:
        """Set a parameter of ``node`` through its ``set_parameters`` service; the service's result."""
        assert self.node is not None
        client = self.node.create_client(SetParameters, f'/{node}/set_parameters')
        try:
            self.wait_for(lambda: client.service_is_ready(), timeout, f'the service /{node}/set_parameters')
            req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
            future = client.call_async(req)
            self.wait_for(future.done, timeout, f'/{node}/set_parameters to answer')
            result = future.result()
            assert result is not None
            return result.results[0]
        finally:
            self.node.destroy_client(client)

    # -- what was seen ---------------------------------------------------------------------------
    def diag(self, name: str) -> tuple[int, str, dict[str, str]] | None:
        """The latest (level, message, key-values) of the status ``name`` (e.g. 'mock_hardware: governor')."""
        return self._latest.get(name)

    @property
    def goal_reached(self) -> bool:
        """Whether a guidance status said goal_reached."""
        return any(s.get('goal_reached') == 'True' for s in self.status)

    def truth_at(self, t: float) -> Truth:
        """The ground truth interpolated at stamp ``t`` [s] (clamped to the samples received)."""
        if not self.truth:
            msg = 'no ground_truth received'
            raise AssertionError(msg)
        rows = sorted(self.truth, key=lambda r: r.t)
        if t <= rows[0].t:
            return rows[0]
        for a, b in zip(rows, rows[1:]):
            if a.t <= t <= b.t:
                k = (t - a.t) / (b.t - a.t) if b.t > a.t else 0.0
                mix = [u + k * (w - u) for u, w in zip((a.x, a.y, a.theta, a.v, a.omega),
                                                       (b.x, b.y, b.theta, b.v, b.omega))]
                return Truth(t, *mix)
        return rows[-1]

    def arrival(self) -> float:
        """The planned arrival time [s] of the latest guidance status that has one (nan if none)."""
        for s in reversed(self.status):
            value = float(s.get('arrival_time', 'nan'))
            if math.isfinite(value):
                return value
        return math.nan
