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

import operator
import struct
import time
from collections.abc import Callable, Mapping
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


def clock_decoder() -> Callable[[bytes], int]:
    """Serialized rosgraph_msgs/Clock -> its time [ns] (the generated decoder, bag/decode.py)."""
    from rosgraph_msgs.msg import Clock

    clock = message_decoder(Clock)
    return lambda data: stamp_ns(clock(data).clock)


#: One input of an instant: (priority within the instant, the message, its relative name, the writer's append).
_Item = tuple[int, BagMessage, str, Callable[[int, bytes], None]]


class _Instants:
    """Hands the instants of a replay to the session: parameter changes, timers in gaps, inputs written and fed."""

    def __init__(self, session: ControllerSession, p: ReplayParams, has_clock: bool, contract: bool) -> None:
        self.session = session
        self.changes = sorted(p.changes, key=lambda c: c[0])
        self.change = 0
        self.has_clock = has_clock
        self.clock_ns = clock_decoder()
        self.contract = contract
        self.inputs = 0
        self.t0: int | None = None
        self.started = False

    def flush(self, group: list[_Item]) -> None:
        """Hand over one instant (messages of one log time), then empty ``group``."""
        # /clock stored before the instant's first input: time moved on its own first (e.g. before the
        # walk starts), so its timers fire before the inputs, as they did live
        lead = 0
        while lead < len(group) and group[lead][2] == '/clock':
            lead += 1
        if 0 < lead < len(group):
            head = group[:lead]
            del group[:lead]
            self.handle(head)
        self.handle(group)
        group.clear()

    def handle(self, items: list[_Item]) -> None:
        """The instant's time, the parameter changes due by then, the timers of a gap, then its inputs."""
        session = self.session
        if self.contract:
            items.sort(key=_BY_PRIORITY)
        t = items[0][1].log_time_ns
        if self.has_clock:
            for _, m, rel, _ in items:
                if rel == '/clock':
                    t = max(t, self.clock_ns(m.data))
        changes = self.changes
        while self.change < len(changes) and changes[self.change][0] <= t:
            _, name, value = changes[self.change]
            session.set_parameter(name, value)
            self.change += 1
        if not self.has_clock and self.started and t - session.now_ns <= MAX_GAP_NS:
            session.fire_timers_before(t)
        messages = []
        for _, m, rel, append in items:
            append(m.log_time_ns, m.data)
            if rel != '/clock':
                messages.append((rel, m))
                if self.t0 is None and rel == 'wheel_states':
                    self.t0 = stamp_ns(session.decode(rel, m).header.stamp)
        session.instant(t, messages)
        self.inputs += len(messages)
        self.started = True


_BY_PRIORITY = operator.itemgetter(0)


def run_loop(reader: Reader, session: ControllerSession, writer: Any, feed: Mapping[str, str],
             recorded_out: Mapping[str, str], p: ReplayParams, progress: ProgressFn | None,
             contract: bool) -> tuple[dict[str, list[Any]], int, int, float, float]:
    """The lock-step loop; returns (recorded output rows, t0 ns, inputs handed over, span s, wall s)."""
    total = sum(reader.topics[t].message_count for t in (*feed, *recorded_out))
    step = max(1, total // 200)
    recorded_raw: dict[str, list[bytes]] = {rel: [] for rel in recorded_out.values()}
    instants = _Instants(session, p, '/clock' in feed.values(), contract)
    # topic -> (relative name, priority within an instant, writer append)
    route = {topic: (rel, PRIORITY[rel], writer.appender(topic)) for topic, rel in feed.items()}
    recorded = {topic: recorded_raw[rel].append for topic, rel in recorded_out.items()}
    group: list[_Item] = []
    group_ns = -1  # log time of the instant in ``group``
    first_ns: int | None = None
    last_ns = 0
    done = 0
    flush = instants.flush
    wall0 = time.perf_counter()
    for m in reader.messages([*feed, *recorded_out]):
        done += 1
        r = route.get(m.topic)
        if r is None:
            recorded[m.topic](m.data)
            continue
        t = m.log_time_ns
        if t != group_ns:
            if group:
                flush(group)
            group_ns = t
            if first_ns is None:
                first_ns = t
        group.append((r[1], m, r[0], r[2]))
        last_ns = t
        if progress is not None and done % step == 0:
            progress(done, total)
    if group:
        flush(group)
    sync = getattr(writer, 'sync', None)
    if sync is not None:
        sync()  # a writer in a child process: every record written, within the loop's time
    wall = time.perf_counter() - wall0
    if progress is not None:
        progress(total, total)
    span = (last_ns - first_ns) * 1e-9 if first_ns is not None else 0.0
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
