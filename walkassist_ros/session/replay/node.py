"""The mpc_controller node of a replay: in a private Context and a namespace of its own, fed by hand.

``transport='direct'`` hands each input to the subscription's callback decoded as rclpy
would (:mod:`walkassist_ros.bag.decode`) and runs the node's due timers as the executor
would; ``transport='topics'`` publishes the recorded bytes on DDS and takes each from the
subscription. The outputs are taken at the node's publishers and written as canonical CDR.
"""

from __future__ import annotations

import inspect
import itertools
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from walkassist_ros.bag.decode import message_decoder
from walkassist_ros.bag.encode import canonical_encoder
from walkassist_ros.bag.errors import ReaderError
from walkassist_ros.bag.reader import BagMessage
from walkassist_ros.session.replay.compare import COMPARED
from walkassist_ros.session.replay.errors import ReplayError

_COUNTER = itertools.count()
#: A due time [ns] beyond any session: no ROS-clock timer armed.
_NEVER = 1 << 63

#: Inputs of the controller, in the order they are handed over within one instant (after /clock).
INPUTS: tuple[str, ...] = ('waypoints', 'user_force', 'imu', 'wheel_states')
#: Outputs of the controller written to the replay bag.
OUTPUTS: tuple[str, ...] = ('wheel_torque_cmd', 'odom', 'plan', 'guidance_status', '/diagnostics')
PRIORITY = {'/clock': 0, 'waypoints': 1, 'user_force': 2, 'imu': 3, 'wheel_states': 4}


def still_clock() -> float:
    """The guidance's step-budget clock in a replay: always 0 s (see ``ControllerSession._freeze_step_budget``)."""
    return 0.0


def msgtype_of(cls: Any) -> str:
    """The ``pkg/msg/Type`` name of a message class."""
    return f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'


class ControllerSession:
    """The controller node under replay, its taps and the clock (one replay)."""

    def __init__(self, values: Mapping[str, Any], out_names: Mapping[str, str], writer: Any, transport: str,
                 timeout: float, quiet: bool) -> None:
        """Build the controller with parameter ``values``; outputs go to ``writer`` (see the class)."""
        import rclpy
        from rclpy.clock import ClockType
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.logging import LoggingSeverity
        from rclpy.parameter import Parameter

        from walkassist_ros.nodes.mpc_controller import MpcController

        self.ns = f'/walkassist_replay_{os.getpid()}_{next(_COUNTER)}'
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
            # (the override set without ``with handle``: the replay's one thread is the clock's only user)
            self._set_override = self.clock.handle.set_ros_time_override
            self._time_point = rclpy_implementation.rcl_time_point_t
            self.now_ns = self.clock.now().nanoseconds
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            self._tap_outputs(out_names, writer)
            self._find_inputs()
            # direct transport: the node's timers run without the executor's wait set (same order)
            # (QoS event handlers of its publishers and subscriptions never fire without DDS peers)
            from rclpy.event_handler import EventHandler

            node = self.node
            others = [*node.guards, *node.services, *node.clients,
                      *(w for w in node.waitables if not isinstance(w, EventHandler))]
            self._timer_list = list(node.timers)  # node.timers is a generator over the node's list
            self._watch_timers()
            self.direct_timers = (transport == 'direct' and not others
                                  and not any(inspect.iscoroutinefunction(t.callback) for t in node.timers))
            if transport == 'topics':
                self._setup_topics()
        except BaseException:
            self.close()
            raise

    def _tap_outputs(self, out_names: Mapping[str, str], writer: Any) -> None:
        """Taps on the node's publishers: every output is written to ``writer`` as it is published."""
        self.counts: dict[str, int] = {}
        self.taken: dict[str, list[tuple[Any, tuple[float, ...], bool]]] = {t: [] for t in COMPARED}
        for pub in self.node.publishers:
            rel = self._relative(pub.topic_name)
            if rel not in out_names:
                continue
            name = out_names[rel]
            writer.add_topic(name, msgtype_of(pub.msg_type), [pub.qos_profile])
            self.counts[rel] = 0
            key = COMPARED.get(rel, (None,))[0]
            pub.publish = self._tap(  # type: ignore[method-assign,assignment]
                rel, key, writer.appender(name, locked=False), canonical_encoder(pub.msg_type))
        missing = [t for t in out_names if t not in self.counts and t != '/diagnostics']
        if missing:
            msg = f'the mpc_controller node publishes no {", ".join(missing)} (its topics changed?)'
            raise ReplayError(msg)

    def _find_inputs(self) -> None:
        """The node's subscriptions of the inputs, their decoders and what the direct transport calls."""
        self.subs: dict[str, Any] = {}
        for sub in self.node.subscriptions:
            rel = self._relative(sub.topic_name)
            if rel in PRIORITY and rel != '/clock':
                self.subs[rel] = sub
        missing = [t for t in INPUTS if t not in self.subs]
        if missing:
            msg = f'the mpc_controller node subscribes no {", ".join(missing)} (its topics changed?)'
            raise ReplayError(msg)
        from walkassist_ros.nodes.cdr_inputs import PARSERS, fields_decoder

        self.decoders = {rel: message_decoder(sub.msg_type) for rel, sub in self.subs.items()}
        #: relative name -> (the subscription's callback, the decoder): what the direct transport calls; a raw
        #: subscription of an input with a parser (nodes/cdr_inputs.py) takes the parsed fields, as it would
        #: from its own bytes
        self._feed = {rel: (sub.callback, fields_decoder(sub.msg_type) if sub.raw and sub.msg_type in PARSERS
                            else self.decoders[rel]) for rel, sub in self.subs.items()}

    def _relative(self, name: str) -> str:
        return name[len(self.ns) + 1:] if name.startswith(self.ns + '/') else name

    def _tap(self, rel: str, key: Callable[[Any], Any] | None, append: Callable[[int, bytes], None],
             encode: Callable[[Any], bytes]) -> Callable[[Any], None]:
        """The publish of output ``rel``: written (``append(log time ns, data)``), counted, its key kept if compared."""
        counts = self.counts
        rows = self.taken.get(rel)
        session = self
        if key is None or rows is None:
            def publish(msg: Any) -> None:
                append(session.now_ns, encode(msg))  # the node clock: the value set last
                counts[rel] += 1
            return publish
        keep = rows.append

        def publish_kept(msg: Any) -> None:
            append(session.now_ns, encode(msg))  # the node clock: the value set last
            counts[rel] += 1
            keep(key(msg))
        return publish_kept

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

    def _watch_timers(self) -> None:
        """The node's timers by clock, all watched: a reset or cancel makes :attr:`_ros_due` and :attr:`_idle` stale.

        A ROS-clock timer falls due only when the node clock reaches its next call or when it is
        reset (a cancelled one never), so the time of the earliest (``_ros_due``, ns) tells when
        one can be ready; the others (the steady-clock step timer, armed by a reset) are asked
        at every instant unless all are cancelled (``_idle``): then only a reset arms one.
        """
        self.timers = [t for t in self._timer_list if t.clock.clock_type == self._ros_time]
        steady = [t for t in self._timer_list if t.clock.clock_type != self._ros_time]
        for tm in steady:
            if tm.timer_period_ns:
                # a wall-clock delay means nothing on the bag's time: the timer fires when it is armed
                # (the controller's asynchronous step, STEP_DELAY after its slot sample live)
                tm.timer_period_ns = 0
        self._other_timers = [t.handle for t in steady]
        self._ros_due: int | None = None
        self._idle = False
        for tm in self._timer_list:
            if getattr(tm, '_replay_watched', False):
                continue
            ros = tm.clock.clock_type == self._ros_time
            for name in ('reset', 'cancel'):
                tm.__dict__[name] = self._stale_after(getattr(tm, name), ros)
            tm._replay_watched = True  # type: ignore[attr-defined]

    def _stale_after(self, method: Callable[..., Any], ros: bool) -> Callable[..., Any]:
        """``method`` (a timer's reset or cancel) that first marks :attr:`_ros_due` (``ros``) or :attr:`_idle` stale."""
        def call_ros(*args: Any, **kwargs: Any) -> Any:
            self._ros_due = None
            return method(*args, **kwargs)

        def call_other(*args: Any, **kwargs: Any) -> Any:
            self._idle = False
            return method(*args, **kwargs)
        return call_ros if ros else call_other

    def _run_timers(self) -> None:
        """What the executor does with ready timers, without building a wait set for each round.

        As ``Executor._wait_for_ready_callbacks``: take the timers ready now (one "wait"),
        run them in the node's order, skipping one that an earlier callback cancelled
        (``is_timer_ready`` checked again), ``call_timer`` before its callback; then look
        again, until none is ready. Only for a node whose entities are subscriptions (fed
        directly) and timers with plain callbacks (``direct_timers``). Before the node clock
        reaches the earliest ROS-clock timer's next call, only the other timers are asked
        (see :meth:`_watch_timers`).
        """
        due = self._ros_due
        if due is None:
            due = self._ros_due = self._next_due() or _NEVER
        if self.now_ns < due:
            for h in self._other_timers:
                if h.is_timer_ready():
                    break
            else:
                self._idle = all(h.is_timer_canceled() for h in self._other_timers)
                return
        timers = self._timer_list
        for _ in range(100_000):
            ready = [tm for tm in timers if tm.handle.is_timer_ready()]
            if not ready:
                self._idle = all(h.is_timer_canceled() for h in self._other_timers)
                return
            self._ros_due = None  # callbacks run: the next calls move on (or a timer was reset)
            for tm in ready:
                if tm.handle.is_timer_ready():
                    tm.handle.call_timer()
                    tm.callback()
        msg = "the controller's timers stay ready: a timer of period 0 that is never cancelled?"
        raise ReplayError(msg)

    def _set_clock(self, t_ns: int) -> None:
        """The node clock's ROS time override to ``t_ns`` (``ROSClock.set_ros_time_override`` without a Time)."""
        self._set_override(self._time_point(t_ns, self._ros_time))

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
                self._set_override(self._time_point(t_ns, self._ros_time))  # (_set_clock)
            feed = self._feed
            for rel, m in messages:
                callback, decode = feed[rel]
                try:
                    msg = decode(m.data)
                except ReaderError as err:
                    raise self._corrupt(m, err) from None
                callback(msg)
        if self.direct_timers:
            due = self._ros_due
            if due is None or self.now_ns >= due or not self._idle:
                self._run_timers()  # (else none can be ready, see _watch_timers)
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
            raise self._corrupt(m, err) from None

    @staticmethod
    def _corrupt(m: BagMessage, err: ReaderError) -> ReaderError:
        msg = f'{m.topic} at log time {m.log_time_ns} ns: {err}'
        return ReaderError(msg)

    def _freeze_step_budget(self) -> None:
        """Give the controller's guidance a clock that stands still: no step is cut short by the machine's load.

        The step budget (guidance.step_budget, on time.perf_counter) guards the live walker's
        control period; in a replay it would make the output depend on how busy this machine
        is, and a replay must give the same bytes for the same bag and parameters. The
        controller's /diagnostics rate limit (``Diagnostics.clock``, wall s) stands still too.
        """
        guidance = getattr(self.node, '_guidance', None)
        if guidance is not None and hasattr(guidance, 'clock'):
            guidance.clock = still_clock
        # the same for the rate limit of /diagnostics (a change published at once or deferred)
        diagnostics = getattr(self.node, 'diagnostics', None)
        if diagnostics is not None and hasattr(diagnostics, 'clock'):
            diagnostics.clock = still_clock

    def set_parameter(self, name: str, value: Any) -> None:
        """A recorded run-time parameter change."""
        from rclpy.parameter import Parameter

        result = self.node.set_parameters([Parameter(name, value=value)])
        self._freeze_step_budget()  # a parameter change may have made a new Guidance
        self._timer_list = list(self.node.timers)  # a parameter callback may have made a timer
        self._watch_timers()  # (and changed a period)
        if result and not result[0].successful:
            msg = f'recorded parameter change {name} = {value!r} refused by the controller: {result[0].reason}'
            raise ReplayError(msg)

    def close(self) -> None:
        """Destroy the node and its executor and shut the private Context down."""
        import rclpy

        if self.executor is not None:
            self.executor.shutdown()
        for node in self.nodes:
            node.destroy_node()
        self.nodes = []
        rclpy.try_shutdown(context=self.context)
