"""Replay a recorded session through the real mpc_controller node, deterministically, as fast as it goes.

:func:`replay` builds the node of ``walkassist_ros.nodes.mpc_controller`` (its public
constructor, in this process, in a private rclpy Context, ``use_sim_time: true``, in a
namespace of its own with /clock remapped into it, so that nothing else on the DDS domain
reaches it) and feeds it the recorded inputs (``waypoints``, ``user_force``, ``imu``,
``wheel_states``) on simulated time taken from the bag. It writes a bag (the
:class:`~walkassist_ros.bag.Writer`) with the inputs as recorded (byte for byte, with their
log times) and the controller's new outputs (``wheel_torque_cmd``, ``odom``, ``plan``,
``guidance_status``, ``/diagnostics``), and compares the replayed commands with the
recorded ones (:class:`Comparison`: max and mean difference, first divergence).

Lock-step (what makes it deterministic):

1. The bag is read in log-time order and cut into *instants* (messages of equal log
   time: on simulated time, one sample's inputs). Within an instant (``order``) the
   messages go either in the contract's order: /clock, waypoints, user_force, imu,
   wheel_states last, as the topic-level mock publishes them from one thread, so that a
   sample's torque uses the force and slope of the same instant whatever order the
   recorder stored them in; or in the recorded order, which is the best evidence when
   the inputs came from independent publishers (the CAN nodes' receive threads race: the
   controller may answer a wheel state before that instant's imu arrives, and the
   recorder, a subscriber beside it, sees nearly the same order). ``auto`` takes the
   contract's order when the bag's /parameter_events show a mock_hardware with
   ``interface: topics``, else the recorded one. On wall-clock time every message is an
   instant of its own and the two agree.
2. Time: the instant's time is its log time, or a recorded /clock value if later; the
   node clock never goes back. Before it is set, every ROS-clock timer of the node that
   falls due earlier fires at its own time (so the watchdog sees a gap in the inputs as it
   did live); timers due at the instant fire after its inputs, as they do live.
3. Each input is handed to the node's subscription and the node is spun until it is idle
   (its timers, including the asynchronous guidance step armed by a slot sample) before the
   next instant. ``transport='direct'`` (default, fastest) calls the subscription's callback
   with the message decoded as rclpy would (:mod:`walkassist_ros.bag.decode`, equal to
   ``deserialize_message``), which is what the executor does with a message it takes, and
   runs the node's due timers as the executor would, without its wait set;
   ``transport='topics'`` publishes /clock and the recorded bytes on DDS, one message at a
   time, takes each from the node's subscription as the executor does (rclpy's
   deserialization; bounded by ``timeout``) and runs its callback, and spins the node's
   executor for its timers. Both give the same bytes (a test holds them to it).
4. The outputs are taken at the node's publishers as it publishes them (stamped with the
   node clock), serialized to canonical CDR (:mod:`walkassist_ros.bag.encode`, the bytes of
   :mod:`walkassist_ros.bag.canonical`: rclpy leaves the CDR padding uninitialised) and
   written in that order; the output bag is chunked by size only (no wall-clock flushes),
   so the same inputs and parameters give a byte-identical bag.

The bag is read by a chunk parser of its own (:func:`_chunk_messages`, the same stream as
``Reader.messages()``, about 4 x faster); the recorded commands are compared by reading
their CDR directly. :func:`bench_replay` measures the real-time factor.

Parameters of the replayed node, later entries overriding earlier ones: the library
Config of ``config/walkassist.yaml`` and the node's defaults; the parameters the recorded
controller declared (``/parameter_events`` in the bag, if recorded); the initial pose from
the first recorded odom (if the bag has no recorded parameters); the YAML given
(``--params``, ROS 2 parameter-file layout, sections ``/**`` and ``mpc_controller``).
Parameter changes recorded during the session are applied at their log time, except for
names the YAML sets. A bag whose recorded controller declared no ``load.*`` (one from before
the load estimate, docs/load.md) replays with ``load.enabled`` false, as it ran.
"""

from __future__ import annotations

import bisect
import contextlib
import gc
import heapq
import inspect
import itertools
import math
import operator
import os
import shutil
import statistics
import struct
import tempfile
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .decode import message_decoder
from .encode import canonical_encoder
from .errors import BagError, ReaderError
from .reader import BagMessage, Reader
from .series import find_topics, stamp_ns

__all__ = ['INPUTS', 'OUTPUTS', 'Comparison', 'ReplayError', 'ReplayResult', 'bench_replay', 'default_output',
           'record_session', 'replay']

#: Inputs of the controller, in the order they are handed over within one instant (after /clock).
INPUTS: tuple[str, ...] = ('waypoints', 'user_force', 'imu', 'wheel_states')
#: Outputs of the controller written to the replay bag.
OUTPUTS: tuple[str, ...] = ('wheel_torque_cmd', 'odom', 'plan', 'guidance_status', '/diagnostics')
_PRIORITY = {'/clock': 0, 'waypoints': 1, 'user_force': 2, 'imu': 3, 'wheel_states': 4}
_TRANSPORTS = ('direct', 'topics')
#: Order of the inputs within one instant (see the module doc, 1.).
ORDERS = ('auto', 'contract', 'recorded')
#: Without /clock in the bag, timers due inside a gap of at most this much are fired at their times (ns).
_MAX_GAP_NS = 10_000_000_000
#: Output chunks are closed by size only (no wall-clock flush interval).
_NO_TIME_FLUSH = math.inf
_COUNTER = itertools.count()
ProgressFn = Callable[[int, int], None]


class ReplayError(BagError):
    """A session cannot be replayed (missing topic, wrong type, the controller did not answer, bad parameters)."""


# -------------------------------------------------------------------------------------------------
# Results
# -------------------------------------------------------------------------------------------------

@dataclass
class Comparison:
    """Recorded against replayed values of one output topic, matched sample by sample."""

    topic: str
    #: What is compared and its unit, e.g. 'effort' and 'N m'.
    quantity: str
    unit: str
    recorded: int
    replayed: int
    matched: int
    #: Largest and mean absolute difference over the matched samples (in ``unit``).
    max_diff: float
    mean_diff: float
    #: Samples whose difference exceeds the tolerance (or whose holding-brake request differs).
    diverged: int
    #: Walk time [s] (since the first wheel_states stamp) of the first diverging sample, or None.
    first_divergence: float | None
    #: Samples whose holding-brake request differs (wheel_torque_cmd only).
    hold_mismatch: int = 0

    def row(self) -> str:
        """One line of the comparison table."""
        first = '-' if self.first_divergence is None else f'{self.first_divergence:.3f} s'
        extra = f', hold differs {self.hold_mismatch}x' if self.hold_mismatch else ''
        return (f'{self.topic:<18} {self.quantity + " [" + self.unit + "]":<18} '
                f'{self.matched:>6}/{self.recorded:<6} {self.max_diff:>11.4g} {self.mean_diff:>11.4g} '
                f'{self.diverged:>8} {first:>12}{extra}')


@dataclass
class ReplayResult:
    """What :func:`replay` did: paths, counts, timing and the comparison."""

    bag: Path
    out: Path
    transport: str
    #: Order of the inputs within an instant: 'contract' or 'recorded'.
    order: str
    inputs: int
    outputs: dict[str, int]
    #: Span of the replayed session's log times, s.
    sim_duration: float
    #: Wall time of the lock-step loop (reading, controller, writing), s.
    wall_time: float
    comparisons: list[Comparison] = field(default_factory=list)
    #: The parameters the controller ran with (name -> value) and where they came from.
    parameters: dict[str, Any] = field(default_factory=dict, repr=False)
    parameter_sources: list[str] = field(default_factory=list)
    #: Walk time zero (the first wheel_states stamp), ns.
    t0_ns: int = 0
    tolerance: float = 0.0

    @property
    def real_time_factor(self) -> float:
        """Session seconds replayed per wall second."""
        return self.sim_duration / self.wall_time if self.wall_time > 0 else math.inf

    def comparison(self, topic: str) -> Comparison | None:
        """The comparison of ``topic`` (relative name, e.g. 'wheel_torque_cmd')."""
        return next((c for c in self.comparisons if c.topic == topic), None)

    @property
    def identical(self) -> bool:
        """True if every recorded sample of the compared topics was replayed and matched within the tolerance."""
        return all(c.diverged == 0 and c.matched == c.recorded for c in self.comparisons)

    def format(self) -> str:
        """The text ``walkassist replay`` prints."""
        lines = [
            f'replayed {self.bag} -> {self.out} ({self.transport}, {self.order} order): {self.inputs} input messages, '
            f'{self.sim_duration:.2f} s of session in {self.wall_time:.2f} s '
            f'({self.real_time_factor:.1f} x real time)',
            f'parameters: {"; ".join(self.parameter_sources)}',
            'outputs: ' + ', '.join(f'{k} {v}' for k, v in self.outputs.items()),
        ]
        if self.comparisons:
            lines.append(f'recorded vs replayed (tolerance {self.tolerance:g}; first divergence in walk time):')
            lines.append(f'{"topic":<18} {"quantity":<18} {"matched":>13} {"max diff":>11} {"mean diff":>11} '
                         f'{"diverged":>8} {"first diverg.":>12}')
            lines += [c.row() for c in self.comparisons]
        else:
            lines.append('no recorded outputs to compare with')
        return '\n'.join(lines)


def default_output(bag: str | os.PathLike[str]) -> Path:
    """``<bag>_replay`` beside the bag (for a .mcap file, beside its directory name)."""
    path = Path(bag)
    stem = path.stem if path.suffix == '.mcap' else path.name
    return path.with_name(f'{stem}_replay')


# -------------------------------------------------------------------------------------------------
# Parameters
# -------------------------------------------------------------------------------------------------

def _specs() -> dict[str, Any]:
    from walkassist_ros.nodes.common import config_param_specs
    from walkassist_ros.nodes.mpc_controller import NODE_SPECS

    return {s.name: s for s in (*config_param_specs(), *NODE_SPECS)}


def _coerce(spec: Any, value: Any) -> Any:
    if isinstance(spec.default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(spec.default, (list, tuple)) and isinstance(value, (list, tuple)):
        if spec.default and all(isinstance(v, float) for v in spec.default):
            return [float(v) for v in value]
        return list(value)
    return value


def yaml_parameters(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parameters of mpc_controller in a ROS 2 parameter file, read by ROS's own parser and applied as ROS does.

    Every section that matches ``/mpc_controller`` (``/**``, ``mpc_controller``, ...) in file
    order, a later one overriding an earlier one (walkassist_ros.rosparams). A parameter no
    walker node declares is refused by name (ParameterError); a file without parameters for
    mpc_controller is a ReplayError.
    """
    from walkassist_ros.rosparams import check_sections, node_parameters, parse_file

    path = Path(path)
    sections = parse_file(path)
    check_sections(path, sections)
    values = node_parameters(sections, 'mpc_controller')
    if not values:
        msg = f'{path}: no parameters for mpc_controller (no section /**, mpc_controller or a wildcard matching it)'
        raise ReplayError(msg)
    return values


def _check_values(path: Path, values: Mapping[str, Any], specs: Mapping[str, Any]) -> None:
    """The file's values against the controller's parameter types and ranges and the library's checks.

    Raises ParameterError naming ``path`` (the controller would refuse the value without naming the file).
    """
    from walkassist_ros.control.errors import ParameterError
    from walkassist_ros.rosparams import config_from_values, config_names

    for name, value in values.items():
        spec = specs[name]
        default = spec.default
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = number
        elif isinstance(default, str):
            ok = isinstance(value, str)
        else:
            ok = isinstance(value, list)
        if not ok:
            msg = f'{path}: {name} must be of the type of its default {default!r}, got {value!r}'
            raise ParameterError(msg)
        low = -math.inf if spec.low is None else spec.low
        high = math.inf if spec.high is None else spec.high
        if number and not low <= value <= high:
            unit = f' {spec.unit}' if spec.unit else ''
            msg = f'{path}: {name} must lie in [{low:g}, {high:g}]{unit}, got {value!r}'
            raise ParameterError(msg)
    config_from_values(path, {k: v for k, v in values.items() if k in config_names()})


def _python_value(value: Any) -> Any:
    from rclpy.parameter import parameter_value_to_python

    v = parameter_value_to_python(value)
    return list(v) if hasattr(v, '__len__') and not isinstance(v, str) else v


@dataclass
class _Params:
    values: dict[str, Any]
    sources: list[str]
    #: (log time ns, name, value) of parameter changes recorded during the session.
    changes: list[tuple[int, str, Any]]
    #: The recorded mock_hardware's ``interface`` parameter (None: no mock in /parameter_events).
    mock_interface: str | None = None


def _parameters(reader: Reader, found: Mapping[str, str], ns: str, params: str | os.PathLike[str] | None
                ) -> _Params:
    from walkassist_ros.control.params import load_config
    from walkassist_ros.nodes.common import config_param_specs

    specs = _specs()
    values: dict[str, Any] = {name: spec.default for name, spec in specs.items()}
    for spec in config_param_specs(load_config()):
        values[spec.name] = spec.default
    sources = ['config/walkassist.yaml and node defaults']
    changes: list[tuple[int, str, Any]] = []
    recorded = 0
    recorded_names: set[str] = set()
    mock_interface: str | None = None
    topic = found.get('/parameter_events')
    node_name = f'{ns}/mpc_controller'
    if topic is not None:
        for m in _chunk_messages(reader, [topic]):
            ev = reader.deserialize(m)
            if ev.node == f'{ns}/mock_hardware':
                for p in ev.new_parameters:
                    if p.name == 'interface':
                        mock_interface = str(_python_value(p.value))
            if ev.node != node_name:
                continue
            for p in ev.new_parameters:
                if p.name in specs:
                    values[p.name] = _coerce(specs[p.name], _python_value(p.value))
                    recorded += 1
                    recorded_names.add(p.name)
            for p in ev.changed_parameters:
                if p.name in specs:
                    changes.append((m.log_time_ns, p.name, _coerce(specs[p.name], _python_value(p.value))))
        if recorded:
            sources.append(f'{recorded} recorded ({topic} of {node_name})')
        if recorded and 'load.enabled' in values and 'load.enabled' not in recorded_names:
            # a controller from before the load estimate (it declared no load.*): replay it as it ran
            values['load.enabled'] = False
            sources.append('load.enabled false (the recorded controller had no load estimate)')
    if not recorded and 'odom' in found:
        first = next(iter(_chunk_messages(reader, [found['odom']])), None)
        if first is not None:
            o = reader.deserialize(first)
            p, q = o.pose.pose.position, o.pose.pose.orientation
            values['initial_pose.x'], values['initial_pose.y'] = float(p.x), float(p.y)
            values['initial_pose.theta'] = math.atan2(2.0 * (q.w * q.z + q.x * q.y),
                                                      1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            sources.append('initial pose from the first recorded odom')
    if params is not None:
        given = yaml_parameters(params)
        known = {k: v for k, v in given.items() if k in specs}
        _check_values(Path(params), known, specs)
        if not known:
            msg = f'{params}: none of its parameters is a parameter of mpc_controller'
            raise ReplayError(msg)
        for name, value in known.items():
            values[name] = _coerce(specs[name], value)
        changes = [c for c in changes if c[1] not in known]
        sources.append(f'{len(known)} from {params}')
    return _Params(values, sources, changes, mock_interface)


# -------------------------------------------------------------------------------------------------
# The replay
# -------------------------------------------------------------------------------------------------

def _still_clock() -> float:
    """The guidance's step-budget clock in a replay: always 0 s (see ``_Session._freeze_step_budget``)."""
    return 0.0


def _msgtype(cls: Any) -> str:
    return f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'


def _effort_key(msg: Any) -> tuple[int, tuple[float, ...], bool]:
    return stamp_ns(msg.header.stamp), tuple(msg.effort), len(msg.position) > 0


def _odom_key(msg: Any) -> tuple[int, tuple[float, ...], bool]:
    p = msg.pose.pose.position
    return stamp_ns(msg.header.stamp), (p.x, p.y), False


def _status_key(msg: Any) -> tuple[str, tuple[float, ...], bool]:
    kv = {k.key: k.value for k in msg.values}
    try:
        return kv.get('t', ''), (float(kv['K_r']), float(kv['K_l'])), kv.get('hold') == 'True'
    except (KeyError, ValueError):
        return kv.get('t', ''), (), False


class _Cdr:
    """A cursor over CDR data (alignment relative to the end of the 4-byte encapsulation header)."""

    __slots__ = ('data', 'p', 'pre')

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[1] not in (0, 1):
            msg = f'not CDR data ({bytes(data[:4]).hex()})'
            raise ReaderError(msg)
        self.data, self.p = data, 4
        self.pre = '<' if data[1] else '>'

    def align(self, n: int) -> None:
        self.p += (-(self.p - 4)) % n

    def uint(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from(self.pre + 'I', self.data, self.p)
        self.p += 4
        return int(v)

    def string(self) -> None:
        n = self.uint()
        self.p += n

    def doubles(self, n: int) -> tuple[float, ...]:
        if not n:
            return ()
        self.align(8)
        v = struct.unpack_from(f'{self.pre}{n}d', self.data, self.p)
        self.p += 8 * n
        return tuple(v)

    def stamp(self) -> int:
        sec, nanosec = struct.unpack_from(self.pre + 'iI', self.data, self.p)
        self.p += 8
        return int(sec) * 1_000_000_000 + int(nanosec)


def _torque_row(data: bytes) -> tuple[int, tuple[float, ...], bool]:
    """(stamp ns, effort, holding brake requested) of a serialized sensor_msgs/JointState."""
    c = _Cdr(data)
    stamp = c.stamp()
    c.string()
    for _ in range(c.uint()):
        c.string()
    position = c.doubles(c.uint())
    c.doubles(c.uint())
    return stamp, c.doubles(c.uint()), len(position) > 0


def _odom_row(data: bytes) -> tuple[int, tuple[float, ...], bool]:
    """(stamp ns, (x, y), False) of a serialized nav_msgs/Odometry."""
    c = _Cdr(data)
    stamp = c.stamp()
    c.string()
    c.string()
    return stamp, c.doubles(3)[:2], False


#: What is compared per output topic: (key function, quantity, unit, distance of two value tuples).
_COMPARED: dict[str, tuple[Callable[[Any], tuple[Any, tuple[float, ...], bool]], str, str]] = {
    'wheel_torque_cmd': (_effort_key, 'effort', 'N m'),
    'odom': (_odom_key, 'position', 'm'),
    'guidance_status': (_status_key, 'K', 'N m s/rad'),
}


def _distance(topic: str, a: tuple[float, ...], b: tuple[float, ...]) -> float:
    if len(a) != len(b):
        return math.inf
    if not a:
        return 0.0
    if topic == 'odom':
        return math.hypot(a[0] - b[0], a[1] - b[1])
    return max(abs(x - y) if not (math.isnan(x) and math.isnan(y)) else 0.0 for x, y in zip(a, b))


def _compare(topic: str, recorded: list[tuple[Any, tuple[float, ...], bool]],
             replayed: list[tuple[Any, tuple[float, ...], bool]], tolerance: float,
             when: Callable[[Any], float | None]) -> Comparison:
    """Match samples by key (stamp; status: its 't'), k-th occurrence with k-th; compare the values."""
    def index(rows: list[tuple[Any, tuple[float, ...], bool]]) -> dict[tuple[Any, int], tuple[tuple[float, ...], bool]]:
        seen: dict[Any, int] = {}
        out = {}
        for key, values, hold in rows:
            k = seen.get(key, 0)
            seen[key] = k + 1
            out[(key, k)] = (values, hold)
        return out

    rec, rep = index(recorded), index(replayed)
    diffs: list[float] = []
    diverged = holds = 0
    first: float | None = None
    keys = [k for k in rec if k in rep]
    for k in keys:
        (a, ha), (b, hb) = rec[k], rep[k]
        d = _distance(topic, a, b)
        hold_diff = topic == 'wheel_torque_cmd' and ha != hb
        holds += hold_diff
        if math.isfinite(d):
            diffs.append(d)
        if d > tolerance or hold_diff:
            diverged += 1
            t = when(k[0])
            if t is not None and (first is None or t < first):
                first = t
    _, quantity, unit = _COMPARED[topic]
    return Comparison(topic=topic, quantity=quantity, unit=unit, recorded=len(rec), replayed=len(rep),
                      matched=len(keys), max_diff=max(diffs) if diffs else 0.0,
                      mean_diff=statistics.fmean(diffs) if diffs else 0.0, diverged=diverged,
                      first_divergence=first, hold_mismatch=holds)


class _Session:
    """The controller node under replay, its taps and the clock (one replay)."""

    def __init__(self, values: Mapping[str, Any], out_names: Mapping[str, str], writer: Any, transport: str,
                 timeout: float, quiet: bool) -> None:
        import rclpy
        from rclpy.clock import ClockType
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.logging import LoggingSeverity
        from rclpy.parameter import Parameter
        from rclpy.time import Time

        from walkassist_ros.nodes.mpc_controller import MpcController

        self.ns = f'/walkassist_replay_{os.getpid()}_{next(_COUNTER)}'
        self._time = Time
        self.transport = transport
        self.timeout = timeout
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
        self.nodes: list[Any] = []
        self.executor: Any = None
        try:
            if quiet:
                rclpy.logging.set_logger_level(f'{self.ns[1:]}.mpc_controller', LoggingSeverity.ERROR)
            overrides = [Parameter(k, value=v) for k, v in values.items()]
            overrides.append(Parameter('use_sim_time', value=True))
            overrides.append(Parameter('start_type_description_service', value=False))
            overrides.append(Parameter('pose_file', value=''))  # a replay starts where the session did
            overrides.append(Parameter('odom.publish_tf', value=False))  # no /tf onto the domain
            self.node = MpcController(context=self.context, namespace=self.ns, enable_rosout=False,
                                      start_parameter_services=False, use_global_arguments=False,
                                      cli_args=['--ros-args', '-r', f'/clock:={self.ns}/clock'],
                                      parameter_overrides=overrides)
            self.nodes.append(self.node)
            self._freeze_step_budget()
            self.clock: Any = self.node.get_clock()
            self._ros_time = ClockType.ROS_TIME
            self.now_ns = self.clock.now().nanoseconds
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            # taps on the publishers: every output is written as it is published
            self.counts: dict[str, int] = {}
            self.taken: dict[str, list[tuple[Any, tuple[float, ...], bool]]] = {t: [] for t in _COMPARED}
            for pub in self.node.publishers:
                rel = self._relative(pub.topic_name)
                if rel not in out_names:
                    continue
                name = out_names[rel]
                msgtype = _msgtype(pub.msg_type)
                writer.add_topic(name, msgtype, [pub.qos_profile])
                self.counts[rel] = 0
                key = _COMPARED.get(rel, (None,))[0]
                pub.publish = self._tap(  # type: ignore[method-assign,assignment]
                    rel, name, key, writer.write, canonical_encoder(pub.msg_type))
            missing = [t for t in out_names if t not in self.counts and t != '/diagnostics']
            if missing:
                msg = f'the mpc_controller node publishes no {", ".join(missing)} (its topics changed?)'
                raise ReplayError(msg)
            self.subs: dict[str, Any] = {}
            for sub in self.node.subscriptions:
                rel = self._relative(sub.topic_name)
                if rel in _PRIORITY and rel != '/clock':
                    self.subs[rel] = sub
            missing = [t for t in INPUTS if t not in self.subs]
            if missing:
                msg = f'the mpc_controller node subscribes no {", ".join(missing)} (its topics changed?)'
                raise ReplayError(msg)
            self.decoders = {rel: message_decoder(sub.msg_type) for rel, sub in self.subs.items()}
            self.timers = [t for t in self.node.timers if t.clock.clock_type == self._ros_time]
            # direct transport: the node's timers run without the executor's wait set (same order)
            # (QoS event handlers of its publishers and subscriptions never fire without DDS peers)
            from rclpy.event_handler import EventHandler

            node = self.node
            others = [*node.guards, *node.services, *node.clients,
                      *(w for w in node.waitables if not isinstance(w, EventHandler))]
            self._timer_list = list(node.timers)  # node.timers is a generator over the node's list
            self.direct_timers = (transport == 'direct' and not others
                                  and not any(inspect.iscoroutinefunction(t.callback) for t in node.timers))
            if transport == 'topics':
                self._setup_topics()
        except BaseException:
            self.close()
            raise

    def _relative(self, name: str) -> str:
        return name[len(self.ns) + 1:] if name.startswith(self.ns + '/') else name

    def _tap(self, rel: str, name: str, key: Callable[[Any], Any] | None, write: Callable[..., None],
             encode: Callable[[Any], bytes]) -> Callable[[Any], None]:
        counts = self.counts
        rows = self.taken.get(rel)
        session = self

        def publish(msg: Any) -> None:
            write(name, session.now_ns, encode(msg))  # the node clock: the value set last
            counts[rel] += 1
            if key is not None and rows is not None:
                rows.append(key(msg))
        return publish

    # -- topics transport -----------------------------------------------------------------------

    def _setup_topics(self) -> None:
        from builtin_interfaces.msg import Time as TimeMsg
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock as ClockMsg

        from walkassist_ros.nodes import topics

        feeder = Node('replay_feeder', context=self.context, namespace=self.ns, enable_rosout=False,
                      start_parameter_services=False, use_global_arguments=False)
        self.nodes.append(feeder)
        self.executor.add_node(feeder)
        self.pubs = {rel: feeder.create_publisher(sub.msg_type, rel, topics.LATCHED_QOS if rel == 'waypoints'
                                                  else topics.CONTROL_QOS)
                     for rel, sub in self.subs.items()}
        self.clock_pub = feeder.create_publisher(ClockMsg, 'clock', 10)
        self._clock_msg = ClockMsg
        self._time_msg = TimeMsg
        clock_subs = [sub for sub in self.node.subscriptions if sub.topic_name == f'{self.ns}/clock']
        if not clock_subs:
            msg = 'replay over topics: the controller does not subscribe /clock (use_sim_time?)'
            raise ReplayError(msg)
        self.clock_sub = clock_subs[0]
        deadline = time.monotonic() + max(self.timeout, 5.0)
        pubs = [*self.pubs.values(), self.clock_pub]
        while any(p.get_subscription_count() < 1 for p in pubs):
            if time.monotonic() > deadline:
                msg = 'replay over topics: the controller did not match the replay publishers'
                raise ReplayError(msg)
            self.executor.spin_once(timeout_sec=0.01)

    def _deliver(self, sub: Any, pub: Any, data: Any, what: str) -> None:
        """Publish ``data`` on DDS, take it from ``sub`` as the executor does, run its callback.

        One message at a time and taken from the one subscription it is for: DDS keeps no
        order across topics, and an executor would run a timer that fell due in between.
        """
        pub.publish(data)
        deadline = time.monotonic() + self.timeout
        while True:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is not None:
                sub.callback(taken[0])
                return
            if time.monotonic() > deadline:
                msg = f'the controller did not receive {what} within {self.timeout:g} s'
                raise ReplayError(msg)
            time.sleep(0.0001)

    # -- lock-step --------------------------------------------------------------------------------

    def spin_idle(self) -> None:
        """Run every callback that is ready now (timers, the asynchronous step) until none is."""
        from rclpy.executors import TimeoutException

        if self.direct_timers:
            self._run_timers()
            return
        wait = self.executor.wait_for_ready_callbacks
        while True:
            try:
                handler, _, _ = wait(timeout_sec=0)
            except TimeoutException:
                return
            handler()
            if handler.exception() is not None:
                raise handler.exception()

    def _run_timers(self) -> None:
        """What the executor does with ready timers, without building a wait set for each round.

        As ``Executor._wait_for_ready_callbacks``: take the timers ready now (one "wait"),
        run them in the node's order, skipping one that an earlier callback cancelled
        (``is_timer_ready`` checked again), ``call_timer`` before its callback; then look
        again, until none is ready. Only for a node whose entities are subscriptions (fed
        directly) and timers with plain callbacks (``direct_timers``).
        """
        timers = self._timer_list
        for _ in range(100_000):
            ready = [tm for tm in timers if tm.handle.is_timer_ready()]
            if not ready:
                return
            for tm in ready:
                if tm.handle.is_timer_ready():
                    tm.handle.call_timer()
                    tm.callback()
        msg = "the controller's timers stay ready: a timer of period 0 that is never cancelled?"
        raise ReplayError(msg)

    def _next_due(self) -> int | None:
        """Node-clock time [ns] at which the next ROS-clock timer falls due (None: none armed)."""
        due = None
        for tm in self.timers:
            left = tm.time_until_next_call()
            if left is not None:
                t = self.now_ns + left
                due = t if due is None or t < due else due
        return due

    def fire_timers_before(self, t_ns: int) -> None:
        """Step the clock to each ROS-clock timer due before ``t_ns`` and run it (a gap in a bag without /clock)."""
        for _ in range(100_000):
            due = self._next_due()
            if due is None or due >= t_ns:
                return
            if due > self.now_ns:
                self.instant(due, ())
            else:
                self.spin_idle()
                if (self._next_due() or t_ns) <= self.now_ns:
                    return  # a timer that stays ready: the executor's business

    def instant(self, t_ns: int, messages: Sequence[tuple[str, BagMessage]]) -> None:
        """Set the node clock to ``t_ns`` (never back), hand over ``messages`` in order, run what fell due."""
        if self.transport == 'topics':
            if t_ns > self.now_ns:
                sec, nanosec = divmod(t_ns, 1_000_000_000)
                stamp = self._clock_msg(clock=self._time_msg(sec=sec, nanosec=nanosec))
                self._deliver(self.clock_sub, self.clock_pub, stamp, f'/clock at {t_ns * 1e-9:.9f} s')
                self.now_ns = t_ns
            for rel, m in messages:
                self._deliver(self.subs[rel], self.pubs[rel], m.data, f'{rel} at {t_ns * 1e-9:.9f} s')
        else:
            if t_ns > self.now_ns:
                self.now_ns = t_ns
                self.clock.set_ros_time_override(self._time(nanoseconds=t_ns, clock_type=self._ros_time))
            subs, decode = self.subs, self.decode
            for rel, m in messages:
                subs[rel].callback(decode(rel, m))
        if self.direct_timers:
            self._run_timers()
            return
        for tm in self.node.timers:
            left = tm.time_until_next_call()
            if left is not None and left <= 0:
                self.spin_idle()
                break

    def decode(self, rel: str, m: BagMessage) -> Any:
        """The input message ``m`` of ``rel`` decoded (ReaderError naming its topic and log time)."""
        try:
            return self.decoders[rel](m.data)
        except ReaderError as err:
            msg = f'{m.topic} at log time {m.log_time_ns} ns: {err}'
            raise ReaderError(msg) from None

    def _freeze_step_budget(self) -> None:
        """Give the controller's guidance a clock that stands still: no step is cut short by the machine's load.

        The step budget (guidance.step_budget, on time.perf_counter) guards the live walker's
        control period; in a replay it would make the output depend on how busy this machine
        is, and a replay must give the same bytes for the same bag and parameters.
        """
        guidance = getattr(self.node, '_guidance', None)
        if guidance is not None and hasattr(guidance, 'clock'):
            guidance.clock = _still_clock

    def set_parameter(self, name: str, value: Any) -> None:
        """A recorded run-time parameter change."""
        from rclpy.parameter import Parameter

        result = self.node.set_parameters([Parameter(name, value=value)])
        self._freeze_step_budget()  # a parameter change may have made a new Guidance
        self._timer_list = list(self.node.timers)  # a parameter callback may have made a timer
        if result and not result[0].successful:
            msg = f'recorded parameter change {name} = {value!r} refused by the controller: {result[0].reason}'
            raise ReplayError(msg)

    def close(self) -> None:
        import rclpy

        if self.executor is not None:
            self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        self.nodes = []
        rclpy.try_shutdown(context=self.context)


def replay(bag: str | os.PathLike[str], params: str | os.PathLike[str] | None = None,
           out: str | os.PathLike[str] | None = None, *, overwrite: bool = False, transport: str = 'direct',
           tolerance: float = 1e-6, timeout: float = 5.0, progress: ProgressFn | None = None,
           quiet: bool = True, compression: str = 'zstd', order: str = 'auto') -> ReplayResult:
    """Replay the session in ``bag`` through the mpc_controller node; write ``out``; compare (see the module doc).

    ``params``: a ROS 2 parameter YAML for the controller (overrides what the bag recorded).
    ``out`` defaults to ``<bag>_replay``; an existing one is replaced only with ``overwrite``.
    ``transport``: 'direct' (the subscription callbacks, fastest) or 'topics' (DDS, in lock-step).
    ``order`` of the inputs within one instant (equal log times): 'contract' (/clock, waypoints,
    user_force, imu, wheel_states, as the topic-level mock publishes them), 'recorded' (as the
    recorder received them), 'auto' (contract if the bag's /parameter_events show a
    mock_hardware with ``interface: topics``, else recorded).
    ``tolerance`` [the compared unit: N m, m, N m s/rad] separates equal from diverging samples.
    ``timeout`` [s, wall]: how long the 'topics' transport waits for the controller to take a message.
    ``progress(done, total)`` is called with the messages handled so far.
    Raises ReaderError (bag missing, corrupt, ...), ReplayError (missing topic or type, ...),
    WriterError (``out`` exists), ParameterError (a parameter the controller refuses).
    """
    from .writer import Writer

    if transport not in _TRANSPORTS:
        msg = f'transport must be one of {", ".join(_TRANSPORTS)}, got {transport!r}'
        raise ReplayError(msg)
    if order not in ORDERS:
        msg = f'order must be one of {", ".join(ORDERS)}, got {order!r}'
        raise ReplayError(msg)
    bag = Path(bag)
    out_path = Path(out) if out is not None else default_output(bag)
    with Reader(bag) as reader:
        try:
            found, ns = find_topics(reader.topics, [*INPUTS, '/clock', '/parameter_events', *_COMPARED],
                                    required=('wheel_states', 'user_force', 'imu', 'waypoints'),
                                    path=reader.path, purpose='replay')
        except ReaderError as err:
            raise ReplayError(str(err)) from None
        if out_path.resolve() == reader.path.resolve():
            msg = f'{out_path}: the output bag cannot be the input bag'
            raise ReplayError(msg)
        p = _parameters(reader, found, ns, params)
        if order == 'auto':
            order = 'contract' if p.mock_interface == 'topics' else 'recorded'
        out_names = {rel: rel if rel.startswith('/') else f'{ns}/{rel}' for rel in OUTPUTS}
        feed = {found[r]: r for r in (*INPUTS, '/clock') if r in found}
        recorded_out = {found[r]: r for r in _COMPARED if r in found}
        # trim=False: the inputs are copied as recorded, the outputs are canonical (exact length) already
        writer = Writer(out_path, overwrite=overwrite, compression=compression, autoflush=False,
                        flush_interval=_NO_TIME_FLUSH, trim=False,
                        custom_data={'walkassist.replay_of': str(reader.path.name)})
        writer.open()
        session: _Session | None = None
        try:
            for topic in feed:
                info = reader.topics[topic]
                writer.add_topic(topic, info.type, info.offered_qos_profiles,
                                 type_description_hash=info.type_description_hash or None)
            session = _Session(p.values, out_names, writer, transport, timeout, quiet)
            with _gc_frozen():
                result = _run(reader, session, writer, feed, recorded_out, p, progress, order == 'contract')
        except BaseException:
            # an incomplete replay bag would mislead: remove what this call wrote
            if session is not None:
                session.close()
                session = None
            writer.close()
            shutil.rmtree(out_path, ignore_errors=True)
            raise
        finally:
            if session is not None:
                session.close()
            writer.close()
    recorded_rows, t0_ns, inputs, span, wall = result
    when = _walk_time(t0_ns)
    comparisons = [_compare(rel, recorded_rows[rel], session.taken[rel], tolerance,
                            when if rel != 'guidance_status' else _status_time(t0_ns))
                   for rel in _COMPARED if rel in recorded_rows]
    return ReplayResult(bag=reader.path, out=out_path, transport=transport, order=order, inputs=inputs,
                        outputs=dict(session.counts), sim_duration=span, wall_time=wall,
                        comparisons=comparisons, parameters=p.values, parameter_sources=p.sources, t0_ns=t0_ns,
                        tolerance=tolerance)


@contextlib.contextmanager
def _gc_frozen() -> Iterator[None]:
    """The objects alive now left out of the cyclic collector's passes while the loop runs.

    The loop allocates a few hundred thousand short-lived objects (freed by reference
    counting); each collection they trigger would also walk everything the process
    already holds (in a process that recorded a session first, about 10^5 objects). Only
    when nothing else has frozen objects (``gc.unfreeze`` would thaw those too).
    """
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()  # garbage among them is collected after unfreeze, as it would have been
    try:
        yield
    finally:
        gc.unfreeze()


def _walk_time(t0_ns: int) -> Callable[[Any], float | None]:
    def when(key: Any) -> float | None:
        return (key - t0_ns) * 1e-9 if isinstance(key, int) else None
    return when


def _status_time(t0_ns: int) -> Callable[[Any], float | None]:
    def when(key: Any) -> float | None:
        try:
            return float(key) - t0_ns * 1e-9
        except (TypeError, ValueError):
            return None
    return when


_CHUNK_HEAD = struct.Struct('<QQQII')  # message start, end, uncompressed size, crc, compression name length
_MSG_HEAD = struct.Struct('<BQHIQQ')  # op, record length, channel, sequence, log time, publish time
_OP_MESSAGE = 0x05
_OP_LEN = struct.Struct('<BQ')  # op, record length
_LOG_TIME = operator.attrgetter('log_time_ns')


def _chunk_messages(reader: Reader, topics: Iterable[str]) -> Iterator[BagMessage]:
    """Messages of ``topics`` in log-time order (file order among equal times), parsed chunk by chunk.

    The same stream as ``Reader.messages(topics)`` at a fraction of the cost (the mcap
    library parses every record in Python and orders them with a Python heap); every
    chunk's CRC is checked. Chunks are taken in order of their first log time, so
    overlapping chunks are merged correctly.
    """
    from mcap.reader import make_reader

    from .storage_mcap import decompress

    wanted = set(topics)
    streams = []
    for path in reader.files:
        streams.append(_file_messages(path, wanted, make_reader, decompress))
    if len(streams) == 1:
        return streams[0]
    return heapq.merge(*streams, key=lambda m: m.log_time_ns)


def _file_messages(path: Path, wanted: set[str], make_reader: Any, decompress: Any) -> Iterator[BagMessage]:
    with path.open('rb') as fh:
        try:
            summary = make_reader(fh).get_summary()
        except Exception as err:  # noqa: BLE001 - the mcap library raises several types
            msg = f'{path}: corrupt MCAP file ({type(err).__name__}: {err})'
            raise ReaderError(msg) from None
        if summary is None:
            msg = f'{path}: the MCAP file has no summary'
            raise ReaderError(msg)
        channels = {cid: (ch.topic, summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else '')
                    for cid, ch in summary.channels.items() if ch.topic in wanted}
        expected = sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in channels) \
            if summary.statistics is not None else None
        # messages read but not yet given, in (log time, file order): a stable sort on the log time;
        # chunks are taken in order of their first log time, so what is older than the next chunk's
        # first message is final
        pending: list[BagMessage] = []
        counter = 0
        head = _MSG_HEAD.unpack_from
        oplen = _OP_LEN.unpack_from
        for ci in sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)):
            if not any(cid in ci.message_index_offsets for cid in channels):
                continue
            if pending and pending[0].log_time_ns < ci.message_start_time:
                k = bisect.bisect_left(pending, ci.message_start_time, key=_LOG_TIME)
                yield from pending[:k]
                del pending[:k]
            fh.seek(ci.chunk_start_offset + 9)
            raw = fh.read(ci.chunk_length - 9)
            try:
                _, _, size, crc, nlen = _CHUNK_HEAD.unpack_from(raw, 0)
                name = raw[32:32 + nlen].decode()
                (rlen,) = struct.unpack_from('<Q', raw, 32 + nlen)
                body = raw[40 + nlen:40 + nlen + rlen]
            except (struct.error, UnicodeDecodeError):
                msg = f'{path}: corrupt chunk at offset {ci.chunk_start_offset}'
                raise ReaderError(msg) from None
            try:
                data = decompress(name, body, size)
            except ReaderError as err:
                msg = f'{path}: chunk at offset {ci.chunk_start_offset}: {err}'
                raise ReaderError(msg) from None
            if crc and zlib.crc32(data) != crc:
                msg = f'{path}: corrupt chunk at offset {ci.chunk_start_offset} (CRC mismatch)'
                raise ReaderError(msg)
            ordered = not pending or pending[-1].log_time_ns <= ci.message_start_time
            last = -1
            append = pending.append
            p, end = 0, len(data)
            try:
                while p < end:
                    op, length = oplen(data, p)
                    if op == _OP_MESSAGE:
                        _, _, cid, _, log_time, pub = head(data, p)
                        topic = channels.get(cid)
                        if topic is not None:
                            if log_time < last:
                                ordered = False
                            last = log_time
                            counter += 1
                            append(BagMessage(topic[0], topic[1], log_time, data[p + 31:p + 9 + length], pub))
                    p += 9 + length
            except struct.error:
                msg = f'{path}: corrupt chunk at offset {ci.chunk_start_offset} (a record runs past its end)'
                raise ReaderError(msg) from None
            if not ordered:
                pending.sort(key=_LOG_TIME)
        seen = counter
        yield from pending
        if expected is not None and seen != expected:
            msg = f'{path}: {expected - seen} messages outside chunks or unindexed (not supported by replay)'
            raise ReaderError(msg)


_CLOCK_LE = struct.Struct('<iI').unpack_from
_CLOCK_BE = struct.Struct('>iI').unpack_from


def _clock_ns(data: bytes) -> int:
    """The time [ns] of a serialized rosgraph_msgs/Clock (its CDR: header, int32 sec, uint32 nanosec)."""
    if len(data) < 12:
        msg = f'/clock: {len(data)} bytes is too short for a rosgraph_msgs/msg/Clock'
        raise ReaderError(msg)
    sec, nanosec = (_CLOCK_LE if data[1] else _CLOCK_BE)(data, 4)
    return sec * 1_000_000_000 + nanosec


def _run(reader: Reader, session: _Session, writer: Any, feed: Mapping[str, str], recorded_out: Mapping[str, str],
         p: _Params, progress: ProgressFn | None,
         contract: bool) -> tuple[dict[str, list[Any]], int, int, float, float]:
    """The lock-step loop; returns (recorded output rows, t0 ns, inputs handed over, span s, wall s)."""
    total = sum(reader.topics[t].message_count for t in (*feed, *recorded_out))
    step = max(1, total // 200)
    recorded_raw: dict[str, list[bytes]] = {rel: [] for rel in recorded_out.values()}
    changes = sorted(p.changes, key=lambda c: c[0])
    has_clock = '/clock' in feed.values()
    # topic -> (relative name, priority within an instant, writer append)
    route = {topic: (rel, _PRIORITY[rel], writer.appender(topic)) for topic, rel in feed.items()}
    recorded = {topic: recorded_raw[rel].append for topic, rel in recorded_out.items()}
    by_priority = operator.itemgetter(0)
    group: list[tuple[int, BagMessage, str, Callable[[int, bytes], None]]] = []
    change = inputs = 0
    t0: int | None = None
    started = False
    first_ns: int | None = None
    last_ns = 0
    done = 0
    instant = session.instant
    wall0 = time.perf_counter()

    def flush() -> None:
        # /clock stored before the instant's first input: time moved on its own first (e.g. before the
        # walk starts), so its timers fire before the inputs, as they did live
        lead = 0
        while lead < len(group) and group[lead][2] == '/clock':
            lead += 1
        if 0 < lead < len(group):
            head = group[:lead]
            del group[:lead]
            handle(head)
        handle(group)
        group.clear()

    def handle(items: list[tuple[int, BagMessage, str, Callable[[int, bytes], None]]]) -> None:
        nonlocal change, inputs, t0, started
        if contract:
            items.sort(key=by_priority)
        t = items[0][1].log_time_ns
        if has_clock:
            for _, m, rel, _ in items:
                if rel == '/clock':
                    t = max(t, _clock_ns(m.data))
        while change < len(changes) and changes[change][0] <= t:
            _, name, value = changes[change]
            session.set_parameter(name, value)
            change += 1
        if not has_clock and started and t - session.now_ns <= _MAX_GAP_NS:
            session.fire_timers_before(t)
        messages = []
        for _, m, rel, append in items:
            append(m.log_time_ns, m.data)
            if rel != '/clock':
                messages.append((rel, m))
                if t0 is None and rel == 'wheel_states':
                    t0 = stamp_ns(session.decode(rel, m).header.stamp)
        instant(t, messages)
        inputs += len(messages)
        started = True

    for m in _chunk_messages(reader, [*feed, *recorded_out]):
        done += 1
        r = route.get(m.topic)
        if r is None:
            recorded[m.topic](m.data)
            continue
        t = m.log_time_ns
        if group and t != group[0][1].log_time_ns:
            flush()
        group.append((r[1], m, r[0], r[2]))
        if first_ns is None:
            first_ns = t
        last_ns = t
        if progress is not None and done % step == 0:
            progress(done, total)
    if group:
        flush()
    wall = time.perf_counter() - wall0
    if progress is not None:
        progress(total, total)
    from diagnostic_msgs.msg import DiagnosticStatus

    status = message_decoder(DiagnosticStatus)
    extract: dict[str, Callable[[bytes], Any]] = {
        'wheel_torque_cmd': _torque_row, 'odom': _odom_row, 'guidance_status': lambda d: _status_key(status(d))}
    rows: dict[str, list[Any]] = {}
    names = {rel: topic for topic, rel in recorded_out.items()}
    for rel, raw in recorded_raw.items():
        row = extract[rel]
        try:
            rows[rel] = [row(data) for data in raw]
        except (ReaderError, struct.error, ValueError) as err:
            msg = f'{names[rel]}: a recorded message is not valid CDR ({err}); nothing to compare with'
            raise ReaderError(msg) from None
    span = (last_ns - first_ns) * 1e-9 if first_ns is not None else 0.0
    return rows, t0 or 0, inputs, span, wall


# -------------------------------------------------------------------------------------------------
# A recorded session (tests, benchmarks) and the benchmark
# -------------------------------------------------------------------------------------------------

def record_session(path: str | os.PathLike[str], scenario: str = 's_shape', *, until: float | None = None,
                   overwrite: bool = False, config: Any = None, controller: Mapping[str, Any] | None = None,
                   timeout: float = 300.0) -> Path:
    """Record a run of the node graph (mock_hardware, mpc_controller, planner) with the recorder; return the bag.

    :func:`walkassist_ros.nodes.graph.run_graph` with ``record``: one process, one executor,
    simulated time in lock-step (the mock's /clock), the recorder started first and recording
    /parameter_events too, so the bag carries the controller's parameters. The run ends at the
    planned arrival at the goal or at walk time ``until`` [s]. ``controller``: extra
    mpc_controller parameters (name -> value).
    """
    from rclpy.parameter import Parameter

    from walkassist_ros.nodes.graph import run_graph

    extra = [Parameter(k, value=v) for k, v in (controller or {}).items()]
    result = run_graph(scenario, config, timeout=timeout, until=until, record=path, record_overwrite=overwrite,
                       controller_overrides=extra, hardware='topics')
    if result.bag is None:
        msg = 'record_session: the run recorded no bag'
        raise ReplayError(msg)
    if until is None and not result.goal_reached:
        msg = f'record_session: {result.message}'
        raise ReplayError(msg)
    return Path(result.bag)


def bench_replay(bag: str | os.PathLike[str] | None = None, repeat: int = 3, transport: str = 'direct'
                 ) -> dict[str, Any]:
    """Real-time factor of :func:`replay` on ``bag`` (default: a freshly recorded S-shaped session).

    Returns the session length [s], the median wall time [s] of the lock-step loop and of the
    whole call (with reading the parameters, the comparison, closing the bag) and their
    real-time factors, over ``repeat`` runs.
    """
    tmp = Path(tempfile.mkdtemp(prefix='walkassist_bench_replay_'))
    try:
        if bag is None:
            t = time.perf_counter()
            bag = record_session(tmp / 's_shape')
            record_wall = time.perf_counter() - t
        else:
            record_wall = None
        loops, totals = [], []
        result = None
        for k in range(repeat):
            t = time.perf_counter()
            result = replay(bag, out=tmp / f'replay_{k}', transport=transport)
            totals.append(time.perf_counter() - t)
            loops.append(result.wall_time)
        assert result is not None
        loop, total = statistics.median(loops), statistics.median(totals)
        return {
            'bag': str(bag), 'transport': transport, 'session_s': result.sim_duration,
            'input_messages': result.inputs, 'outputs': result.outputs,
            'loop_wall_s_median': loop, 'real_time_factor': result.sim_duration / loop,
            'call_wall_s_median': total, 'real_time_factor_call': result.sim_duration / total,
            'identical_to_recording': result.identical, 'repeat': repeat, 'record_wall_s': record_wall,
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
