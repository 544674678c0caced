"""Tests of walkassist_ros.nodes.cdr_inputs: the fields read from CDR equal the decoded message's."""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time as TimeMsg  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

from walkassist_ros.bag import ReaderError  # noqa: E402
from walkassist_ros.bag.decode import message_decoder  # noqa: E402
from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.cdr_inputs import (  # noqa: E402
    PARSERS, fields_decoder, parse_imu, parse_wheel_states, parse_wrench)


def fields_of(msg: Any) -> tuple[Any, ...]:
    """The fields a parser returns, taken from a message object (sequences as tuples)."""
    if isinstance(msg, WrenchStamped):
        f = msg.wrench.force
        return msg.header.stamp, f.x, f.y, f.z
    if isinstance(msg, Imu):
        a = msg.linear_acceleration
        return msg.header.stamp, a.x, a.y, a.z, msg.angular_velocity.z, float(msg.angular_velocity_covariance[0])
    return msg.header.stamp, list(msg.name), tuple(msg.position), tuple(msg.velocity), tuple(msg.effort)


def same(a: tuple[Any, ...], b: tuple[Any, ...]) -> bool:
    """Equal field by field, NaN equal to NaN, names compared as lists, stamps by value and type."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if isinstance(x, TimeMsg) or isinstance(y, TimeMsg):
            if type(x) is not TimeMsg or type(y) is not TimeMsg or (x.sec, x.nanosec) != (y.sec, y.nanosec):
                return False
        elif isinstance(x, (list, tuple)) and x and isinstance(x[0], str) or isinstance(y, list):
            if list(x) != list(y):
                return False
        elif isinstance(x, tuple):
            if len(x) != len(y) or not all(u == v or (math.isnan(u) and math.isnan(v)) for u, v in zip(x, y)):
                return False
        elif not (x == y or (math.isnan(x) and math.isnan(y))):
            return False
    return True


_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1.5, -9.81]))
#: Strings as CDR carries them (UTF-8 C strings: no NUL inside, which rclpy would cut there; no surrogates).
_TEXT = st.one_of(st.sampled_from(['', 'base_link', 'imu_link', 'wheel_right', 'Gehhilfe äöü', '歩行']),
                  st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'), max_size=20))
_STAMPS = st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1))


@st.composite
def messages(draw: st.DrawFn) -> Any:
    """A random WrenchStamped, Imu or JointState (names, lengths and values of every kind)."""
    kind = draw(st.sampled_from([WrenchStamped, Imu, JointState]))
    msg = kind()
    msg.header.stamp.sec, msg.header.stamp.nanosec = draw(_STAMPS)
    msg.header.frame_id = draw(_TEXT)
    if kind is WrenchStamped:
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = (draw(_FLOATS) for _ in range(3))
        msg.wrench.torque.z = draw(_FLOATS)
    elif kind is Imu:
        a, w = msg.linear_acceleration, msg.angular_velocity
        a.x, a.y, a.z, w.x, w.y, w.z = (draw(_FLOATS) for _ in range(6))
        msg.orientation.w = draw(_FLOATS)
        msg.angular_velocity_covariance[0] = draw(st.sampled_from([-1.0, 0.0, 1e-4]))
        msg.linear_acceleration_covariance[8] = draw(_FLOATS)
    else:
        msg.name = draw(st.one_of(st.just(list(topics.WHEEL_NAMES)), st.lists(_TEXT, max_size=3),
                                  st.just([topics.WHEEL_NAMES[0], 'left']), st.just(list(topics.WHEEL_NAMES) * 2)))
        for field in ('position', 'velocity', 'effort'):
            setattr(msg, field, draw(st.lists(_FLOATS, max_size=4)))
    return msg


_PARSE = {WrenchStamped: parse_wrench, Imu: parse_imu, JointState: parse_wheel_states}


@settings(max_examples=400, deadline=None)
@given(msg=messages())
def test_parsed_fields_equal_the_decoded_message(msg: Any) -> None:
    """Of any message, the parser gives the decoded message's fields (rclpy's CDR)."""
    data = serialize_message(msg)
    parsed = _PARSE[type(msg)](data)
    assert parsed is not None
    assert same(parsed, fields_of(message_decoder(type(msg))(data)))
    assert same(parsed, fields_of(msg))


@settings(max_examples=600, deadline=None)
@given(msg=messages(), data=st.data())
def test_damaged_cdr_gives_the_decoders_fields_or_none(msg: Any, data: st.DataObject) -> None:
    """Cut, flipped or grown CDR: the parser gives what the decoder gives, or None where the decoder refuses."""
    raw = bytearray(serialize_message(msg))
    kind = data.draw(st.sampled_from(['cut', 'flip', 'grow']))
    if kind == 'cut':
        raw = raw[:data.draw(st.integers(0, len(raw) - 1))]
    elif kind == 'flip':
        for _ in range(data.draw(st.integers(1, 6))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    else:
        raw += data.draw(st.binary(min_size=1, max_size=40))
    raw = bytes(raw)
    parsed = _PARSE[type(msg)](raw)
    try:
        decoded = message_decoder(type(msg))(raw)
    except ReaderError:
        assert parsed is None
        return
    if parsed is not None:
        assert same(parsed, fields_of(decoded))


def test_big_endian_cdr_is_left_to_the_decoder() -> None:
    """Big-endian CDR (or data too short for a header): None, the full decoder decides."""
    data = serialize_message(WrenchStamped())
    assert parse_wrench(b'\x00\x00' + data[2:]) is None
    assert parse_imu(b'') is None
    assert parse_wheel_states(b'\x00\x01\x00\x00') is None


def test_the_usual_wheel_names_are_the_constant() -> None:
    """The usual names come back as topics.WHEEL_NAMES itself; others as the decoded list."""
    msg = JointState(name=list(topics.WHEEL_NAMES), velocity=[1.0, 2.0])
    assert parse_wheel_states(serialize_message(msg))[1] is topics.WHEEL_NAMES
    msg.name = [topics.WHEEL_NAMES[0], 'wheel_lef']
    assert parse_wheel_states(serialize_message(msg))[1] == [topics.WHEEL_NAMES[0], 'wheel_lef']
    # the padding after the first name is not compared (rclpy leaves it uninitialised)
    data = bytearray(serialize_message(JointState(name=list(topics.WHEEL_NAMES))))
    end = 4 + 12 + 1 + 3 + 8 + len(topics.WHEEL_NAMES[0]) + 1  # encapsulation, stamp and empty frame_id, names
    data[end:end + (-(end - 4)) % 4] = b'\xff' * ((-(end - 4)) % 4)
    assert parse_wheel_states(bytes(data))[1] is topics.WHEEL_NAMES


def test_fields_decoder_gives_fields_a_message_or_a_reader_error() -> None:
    """The replay's decoder: the fields tuple, the whole message for big-endian CDR, ReaderError for not CDR."""
    assert set(PARSERS) == {WrenchStamped, Imu, JointState}
    decode = fields_decoder(WrenchStamped)
    msg = WrenchStamped()
    msg.wrench.force.x = 12.5
    assert decode(serialize_message(msg))[1:] == (12.5, 0.0, 0.0)
    with pytest.raises(ReaderError, match='CDR'):
        decode(b'\x01\x02\x03\x04' * 4)
    big = b'\x00\x00' + serialize_message(msg)[2:]
    assert parse_wrench(big) is None
    try:
        out = decode(big)
    except ReaderError:
        return  # rclpy refuses the swapped header: also a refusal
    assert isinstance(out, WrenchStamped)


def test_imu_reads_the_fields_at_their_offsets() -> None:
    """Each Imu field read is the one named (distinct values in every slot)."""
    msg = Imu()
    msg.header.frame_id = 'abc'  # a frame_id that leaves the doubles unaligned before the padding
    msg.header.stamp.sec, msg.header.stamp.nanosec = 7, 9
    msg.orientation.x = 1.0
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = 2.0, 3.0, 4.0
    msg.angular_velocity_covariance = [5.0 + k for k in range(9)]
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = 20.0, 21.0, 22.0
    stamp, fx, fy, fz, rate, var = parse_imu(serialize_message(msg))
    assert (stamp.sec, stamp.nanosec, fx, fy, fz, rate, var) == (7, 9, 20.0, 21.0, 22.0, 4.0, 5.0)
    assert struct.calcsize('<37d') == 296
