"""The lock-step loop of a replay: instants of equal log time, in order, each handed over and spun idle.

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
   :func:`walkassist_ros.bag.cdr.canonical`: rclpy leaves the CDR padding uninitialised) and
   written in that order; the output bag is chunked by size only (no wall-clock flushes),
   so the same inputs and parameters give a byte-identical bag.
"""

from __future__ import annotations

import math
import operator
import struct
import time
from collections.abc import Callable, Container, Iterator, Mapping, Sequence
from typing import Any

from walkassist_ros.bag.decode import message_decoder
from walkassist_ros.bag.errors import ReaderError
from walkassist_ros.bag.reader import BagMessage, Reader
from walkassist_ros.session.replay.compare import row_extractors
from walkassist_ros.session.replay.node import PRIORITY, ControllerSession
from walkassist_ros.session.replay.params import ReplayParams
from walkassist_ros.session.series import stamp_ns

#: ``progress(done, total)``: messages handled so far, of all.
ProgressFn = Callable[[int, int], None]


#: Without /clock in the bag, timers due inside a gap of at most this much are fired at their times (ns).
MAX_GAP_NS = 10_000_000_000

_TIME = struct.Struct('<iI').unpack_from  # builtin_interfaces/Time (sec, nanosec) in little-endian CDR
_TOPIC = operator.itemgetter(0)  # BagMessage.topic
_DATA = operator.itemgetter(3)  # BagMessage.data


def clock_decoder() -> Callable[[bytes], int]:
    """Serialized rosgraph_msgs/Clock -> its time [ns]: the generated decoder's (bag/decode.py) value and errors.

    Little-endian CDR of at least 12 bytes is read here (header, then sec and nanosec at
    offset 4, which is what the generated decoder reads); anything else goes to the decoder.
    """
    from rosgraph_msgs.msg import Clock

    clock = message_decoder(Clock)

    def clock_ns(data: bytes) -> int:
        if len(data) >= 12 and data[0] == 0 and data[1] == 1:
            sec, nanosec = _TIME(data, 4)
            return sec * 1_000_000_000 + nanosec
        return stamp_ns(clock(data).clock)
    return clock_ns


def _picker(positions: Sequence[int]) -> Callable[[Sequence[Any]], tuple[Any, ...]]:
    """``pick(group)``: the items of ``group`` at ``positions``, as a tuple."""
    if len(positions) > 1:
        return operator.itemgetter(*positions)
    if positions:
        i = positions[0]
        return lambda group: (group[i],)
    return lambda group: ()


class _Part:
    """One hand-over of an instant of one topic sequence: clocks, what to write, the inputs (see ``_Instants.plan``)."""

    __slots__ = ('clocks', 'inputs', 'pick', 'rels', 'wheel', 'write')

    def __init__(self, order: list[int], rels: Sequence[str], topics: Sequence[str], writer: Any) -> None:
        """The messages at positions ``order`` of a group (in handing-over order), of names ``rels``/``topics``."""
        #: positions of the /clock messages, of the inputs (in order), of the first wheel_states (or None)
        self.clocks = tuple(i for i in order if rels[i] == '/clock')
        inputs = [i for i in order if rels[i] != '/clock']
        self.pick = _picker(order)
        self.inputs = _picker(inputs)
        self.rels = tuple(rels[i] for i in inputs)
        self.wheel = next((i for i in inputs if rels[i] == 'wheel_states'), None)
        self.write = writer.batch_appender([topics[i] for i in order], locked=False)


class _Instants:
    """Hands the instants of a replay to the session: parameter changes, timers in gaps, inputs written and fed."""

    def __init__(self, session: ControllerSession, p: ReplayParams, rels: Mapping[str, str], writer: Any,
                 contract: bool) -> None:
        """``rels``: topic -> relative name of the inputs (and /clock) handed over."""
        self.session = session
        self.changes = sorted(p.changes, key=lambda c: c[0])
        self.change = 0
        self.next_change = self.changes[0][0] if self.changes else math.inf
        self.gaps = '/clock' not in rels.values()  # (no /clock: the timers in a gap fire at their times)
        self.clock_ns = clock_decoder()
        self.rels = rels
        self.writer = writer
        self.contract = contract
        self.plans: dict[tuple[str, ...], list[_Part]] = {}
        self.inputs = 0
        self.t0: int | None = None
        self.started = False

    def plan(self, topics: tuple[str, ...]) -> list[_Part]:
        """The hand-overs of an instant whose messages came in on ``topics`` (in that order).

        /clock stored before the instant's first input: time moved on its own first (e.g. before
        the walk starts), so its timers fire before the inputs, as they did live: the leading
        /clock messages are an instant of their own. Within each, the messages go in the
        contract's order (a stable sort by :data:`PRIORITY`) or as recorded.
        """
        rels = [self.rels[t] for t in topics]
        lead = 0
        while lead < len(rels) and rels[lead] == '/clock':
            lead += 1
        spans = [range(lead), range(lead, len(rels))] if 0 < lead < len(rels) else [range(len(rels))]
        parts = []
        for span in spans:
            order = list(span)
            if self.contract:
                order.sort(key=lambda i: PRIORITY[rels[i]])
            parts.append(_Part(order, rels, topics, self.writer))
        self.plans[topics] = parts
        return parts

    def flush(self, group: list[BagMessage], log_ns: int) -> None:
        """Hand over one instant: ``group``, the inputs (and /clock) of log time ``log_ns`` in the recorded order.

        For each hand-over (:meth:`plan`): the instant's time (its log time, or a recorded
        /clock value if later), the parameter changes due by then, the timers of a gap, then
        its messages written and the inputs fed.
        """
        topics = tuple(map(_TOPIC, group))
        parts = self.plans.get(topics)
        if parts is None:
            parts = self.plan(topics)
        session = self.session
        for part in parts:
            t = log_ns
            for i in part.clocks:
                clock = self.clock_ns(group[i].data)
                if clock > t:
                    t = clock
            if t >= self.next_change:
                self._change(t)
            if self.gaps and self.started and t - session.now_ns <= MAX_GAP_NS:
                session.fire_timers_before(t)
            part.write(log_ns, list(map(_DATA, part.pick(group))))
            messages = list(zip(part.rels, part.inputs(group)))
            if self.t0 is None and part.wheel is not None:
                self.t0 = stamp_ns(session.decode('wheel_states', group[part.wheel]).header.stamp)
            session.instant(t, messages)
            self.inputs += len(messages)
            self.started = True

    def _change(self, t: int) -> None:
        """The recorded parameter changes due by time ``t`` [ns]."""
        changes = self.changes
        while self.change < len(changes) and changes[self.change][0] <= t:
            _, name, value = changes[self.change]
            self.session.set_parameter(name, value)
            self.change += 1
        self.next_change = changes[self.change][0] if self.change < len(changes) else math.inf


def _counted(batches: Iterator[list[BagMessage]], total: int, progress: ProgressFn,
             recorded: Container[str]) -> Iterator[list[BagMessage]]:
    """``batches`` one message at a time; ``progress(done, total)`` after every 1/200 of ``total`` that is an input."""
    step = max(1, total // 200)
    done = 0
    for batch in batches:
        for m in batch:
            yield [m]
            done += 1
            if done % step == 0 and m.topic not in recorded:
                progress(done, total)


def run_loop(reader: Reader, session: ControllerSession, writer: Any, feed: Mapping[str, str],
             recorded_out: Mapping[str, str], p: ReplayParams, progress: ProgressFn | None,
             contract: bool) -> tuple[dict[str, list[Any]], int, int, float, float]:
    """The lock-step loop; returns (recorded output rows, t0 ns, inputs handed over, span s, wall s)."""
    total = sum(reader.topics[t].message_count for t in (*feed, *recorded_out))
    recorded_raw: dict[str, list[bytes]] = {rel: [] for rel in recorded_out.values()}
    instants = _Instants(session, p, feed, writer, contract)
    recorded = {topic: recorded_raw[rel].append for topic, rel in recorded_out.items()}
    group: list[BagMessage] = []
    group_ns = -1  # log time of the instant in ``group``
    first_ns: int | None = None
    flush = instants.flush
    wall0 = time.perf_counter()
    batches = reader.message_batches([*feed, *recorded_out])
    if progress is not None:
        batches = _counted(batches, total, progress, recorded)
    for batch in batches:
        for m in batch:
            topic = m[0]
            if topic in recorded:
                recorded[topic](m[3])
                continue
            t = m[2]
            if t != group_ns:
                if group:
                    flush(group, group_ns)
                elif first_ns is None:
                    first_ns = t
                group = [m]
                group_ns = t
            else:
                group.append(m)
    if group:
        flush(group, group_ns)
    wall = time.perf_counter() - wall0
    if progress is not None:
        progress(total, total)
    span = (group_ns - first_ns) * 1e-9 if first_ns is not None else 0.0
    return recorded_rows(recorded_raw, recorded_out), instants.t0 or 0, instants.inputs, span, wall


def recorded_rows(recorded_raw: Mapping[str, list[bytes]], recorded_out: Mapping[str, str]) -> dict[str, list[Any]]:
    """The comparison keys of the recorded outputs (relative name -> rows); ReaderError on a message that is not CDR."""
    extract = row_extractors()
    rows: dict[str, list[Any]] = {}
    names = {rel: topic for topic, rel in recorded_out.items()}
    for rel, raw in recorded_raw.items():
        row = extract[rel]
        try:
            rows[rel] = [row(data) for data in raw]
        except (ReaderError, struct.error, ValueError) as err:
            msg = f'{names[rel]}: a recorded message is not valid CDR ({err}); nothing to compare with'
            raise ReaderError(msg) from None
    return rows
