"""mpc_controller takes its 200 Hz inputs as CDR: decoded like rclpy, and data that is not CDR refuses the input."""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

rclpy = pytest.importorskip('rclpy')

from controller_samples import sample  # type: ignore[import-not-found]  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rclpy.time import Time  # noqa: E402

from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.mpc_controller import MpcController  # noqa: E402


def _messages(t: float) -> dict[str, object]:
    """Force, imu and wheel states of a walker moving at 0.3 m/s, stamped t [s], by topic."""
    return dict(zip((topics.USER_FORCE, topics.IMU, topics.WHEEL_STATES), sample(t, speed=0.3)))


class _Rig:
    """A controller on simulated time, its subscriptions by topic and the torque commands it published."""

    def __init__(self, ctx: rclpy.Context) -> None:
        self.ctl = MpcController(context=ctx, parameter_overrides=[
            Parameter('use_sim_time', value=True), Parameter('pose_file', value=''),
            Parameter('odom.publish_tf', value=False)])
        self.subs = {s.topic_name.lstrip('/'): s for s in self.ctl.subscriptions}
        self.torques: list[tuple[float, float, int]] = []
        pub = next(p for p in self.ctl.publishers if p.topic_name.lstrip('/') == topics.WHEEL_TORQUE_CMD)
        pub.publish = lambda msg: self.torques.append(  # type: ignore[method-assign]
            (msg.effort[0], msg.effort[1], len(msg.position)))

    def feed(self, t: float, *, raw: bool, replace: dict[str, bytes] | None = None) -> None:
        """The inputs of instant t [s] (CDR if ``raw``), some replaced by ``replace``'s data."""
        clock = self.ctl.get_clock()
        clock.set_ros_time_override(Time(nanoseconds=round(t * 1e9), clock_type=clock.clock_type))
        for topic, msg in _messages(t).items():
            data = (replace or {}).get(topic, serialize_message(msg) if raw else msg)
            self.subs[topic].callback(data)


@pytest.fixture
def rigs():
    """Two controllers, each in a private Context."""
    ctxs, made = [], []

    def make() -> _Rig:
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
        ctxs.append(ctx)
        made.append(_Rig(ctx))
        return made[-1]
    yield make
    for rig in made:
        rig.ctl.destroy_node()
    for ctx in ctxs:
        rclpy.try_shutdown(context=ctx)


def test_the_inputs_are_raw_subscriptions() -> None:
    """user_force, imu and wheel_states are subscribed as CDR (raw)."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    try:
        ctl = MpcController(context=ctx, parameter_overrides=[Parameter('pose_file', value='')])
        raw = {s.topic_name.lstrip('/'): s.raw for s in ctl.subscriptions}
        assert raw[topics.USER_FORCE] and raw[topics.IMU] and raw[topics.WHEEL_STATES]
        assert not raw[topics.WAYPOINTS]
        ctl.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_cdr_and_message_objects_give_the_same_commands(rigs) -> None:
    """The same samples as CDR and as message objects give the same torque commands, bit for bit."""
    a, b = rigs(), rigs()
    for k in range(1, 120):
        t = 1.0 + 0.005 * k
        a.feed(t, raw=True)
        b.feed(t, raw=False)
    assert len(a.torques) == len(b.torques) > 100
    assert a.torques == b.torques


def _unusual(t: float, case: str) -> dict[str, object]:
    """The inputs of instant t [s] with one of them valid CDR but unusual (``case``)."""
    msgs = _messages(t)
    force, imu, wheels = (msgs[k] for k in (topics.USER_FORCE, topics.IMU, topics.WHEEL_STATES))
    if case == 'names':
        wheels.name = ['left', 'right']
    elif case == 'no-names':
        wheels.name = []
    elif case == 'one-wheel':
        wheels.velocity = [1.0]
    elif case == 'three-wheels':
        wheels.name = [*topics.WHEEL_NAMES, 'caster']
        wheels.velocity = [*wheels.velocity, 0.0]
    elif case == 'no-positions':
        wheels.position = []
    elif case == 'nan-speed':
        wheels.velocity = [math.nan, 1.0]
    elif case == 'efforts':
        wheels.effort = [1.5, -2.0]
    elif case == 'zero-stamp':
        force.header.stamp.sec = force.header.stamp.nanosec = 0
    elif case == 'inf-force':
        force.wrench.force.y = math.inf
    elif case == 'frame':
        imu.header.frame_id = 'imu_link_with_a_longer_name'
        force.header.frame_id = 'h'
    elif case == 'gyro':
        imu.angular_velocity_covariance[0] = 1e-4
        imu.angular_velocity.z = 0.05
    elif case == 'upside-down':
        imu.linear_acceleration.z = -9.81
    return msgs


@pytest.mark.parametrize('case', ['names', 'no-names', 'one-wheel', 'three-wheels', 'no-positions', 'nan-speed',
                                  'efforts', 'zero-stamp', 'inf-force', 'frame', 'gyro', 'upside-down'])
def test_unusual_valid_inputs_give_the_same_verdicts_as_cdr_and_as_objects(rigs, case: str) -> None:
    """Valid but unusual inputs: as CDR (the parsed fields) and as messages, the same torques, states and reasons."""
    a, b = rigs(), rigs()
    for k in range(1, 80):
        t = 1.0 + 0.005 * k
        for rig, raw in ((a, True), (b, False)):
            clock = rig.ctl.get_clock()
            clock.set_ros_time_override(Time(nanoseconds=round(t * 1e9), clock_type=clock.clock_type))
            for topic, msg in (_unusual(t, case) if 40 <= k < 50 else _messages(t)).items():
                rig.subs[topic].callback(serialize_message(msg) if raw else msg)
    assert len(a.torques) == len(b.torques) > 70
    assert a.torques == b.torques
    state = ('_force_ok', '_force_reason', '_imu_ok', '_imu_reason', '_wheel_ok', '_wheel_reason', '_alpha', '_errors')
    assert [getattr(a.ctl, k) for k in state] == [getattr(b.ctl, k) for k in state]
    levels = {s.name: (s.level, s.message) for s in a.ctl.diagnostics.statuses()}
    assert levels == {s.name: (s.level, s.message) for s in b.ctl.diagnostics.statuses()}


@pytest.mark.parametrize('topic', [topics.USER_FORCE, topics.IMU, topics.WHEEL_STATES])
@pytest.mark.parametrize('data', [b'', b'\x00\x01\x00\x00\x01', b'\x01\x02\x03\x04' * 8],
                         ids=['empty', 'truncated', 'not-cdr'])
def test_data_that_is_not_cdr_refuses_the_input(rigs, topic: str, data: bytes) -> None:
    """Bad CDR on an input: that input is invalid with the decoder's reason; bad wheel states brake at once."""
    rig = rigs()
    for k in range(1, 60):
        rig.feed(1.0 + 0.005 * k, raw=True)
    ctl = rig.ctl
    assert ctl._force_ok and ctl._imu_ok and ctl._wheel_ok  # noqa: SLF001
    before = len(rig.torques)
    rig.feed(1.3, raw=True, replace={topic: data})
    if topic == topics.USER_FORCE:
        assert not ctl._force_ok and 'user_force: ' in ctl._force_reason  # noqa: SLF001
        assert 'CDR' in ctl._force_reason  # noqa: SLF001
    elif topic == topics.IMU:
        assert not ctl._imu_ok and 'imu: ' in ctl._imu_reason and 'CDR' in ctl._imu_reason  # noqa: SLF001
    else:
        assert not ctl._wheel_ok and 'CDR' in ctl._wheel_reason  # noqa: SLF001
        assert len(rig.torques) == before + 1  # the refusal answers with the fault brake, holding
        tau_r, tau_l, held = rig.torques[-1]
        assert held == 2 and math.isfinite(tau_r) and math.isfinite(tau_l)
    assert ctl._errors == 0  # noqa: SLF001 - refused as an input, not a failed callback
    # the next good sample of that input brings it back
    for k in range(61, 70):
        rig.feed(1.0 + 0.005 * k, raw=True)
    assert ctl._force_ok and ctl._imu_ok and ctl._wheel_ok  # noqa: SLF001


@pytest.fixture(scope='module')
def fuzz_rig():
    """One controller fed valid samples, for the hostile-CDR property below (a private Context)."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get('ROS_DOMAIN_ID', '0')))
    rig = _Rig(ctx)
    yield rig
    rig.ctl.destroy_node()
    rclpy.try_shutdown(context=ctx)


_VALID = {topic: serialize_message(msg) for topic, msg in _messages(1.2).items()}


@st.composite
def _hostile(draw: st.DrawFn) -> tuple[str, bytes]:
    """An input topic and data for it: random bytes, or its valid CDR cut, flipped or grown."""
    topic = draw(st.sampled_from(sorted(_VALID)))
    valid = _VALID[topic]
    kind = draw(st.sampled_from(['random', 'cut', 'flip', 'grow', 'big-endian']))
    if kind == 'random':
        return topic, draw(st.binary(max_size=200))
    if kind == 'cut':
        return topic, valid[:draw(st.integers(0, len(valid) - 1))]
    if kind == 'flip':
        data = bytearray(valid)
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        return topic, bytes(data)
    if kind == 'grow':
        return topic, valid + draw(st.binary(min_size=1, max_size=64))
    return topic, b'\x00\x00' + valid[2:]  # the header says big-endian: rclpy's own deserializer decides


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=_hostile())
def test_hostile_cdr_never_fails_a_callback_nor_gives_a_bad_torque(fuzz_rig: _Rig, case: tuple[str, bytes]) -> None:
    """Whatever bytes arrive on an input: no callback fails, every torque is finite and within the limit."""
    topic, data = case
    rig = fuzz_rig
    ctl = rig.ctl
    t = 1.0 + 0.005 * (len(rig.torques) + 1)
    errors = ctl._errors  # noqa: SLF001
    rig.feed(t, raw=True, replace={topic: data})
    assert ctl._errors == errors  # noqa: SLF001
    limit = ctl.config.guidance.torque_limit
    for tau_r, tau_l, _ in rig.torques[-3:]:
        assert math.isfinite(tau_r) and math.isfinite(tau_l)
        assert abs(tau_r) <= limit and abs(tau_l) <= limit
