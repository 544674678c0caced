"""Tests of walkassist_ros.bag.decode and .encode: equal to rclpy's (de)serialization, field by field, byte by byte."""

from __future__ import annotations

import array
import random
from typing import Any

import numpy as np
import pytest
from bag_samples import WALKER_TYPES, make_message

from walkassist_ros.bag import ReaderError, WriterError
from walkassist_ros.bag.cdr import canonical
from walkassist_ros.bag.decode import fast_decoder, message_decoder
from walkassist_ros.bag.encode import canonical_encoder, fast_encoder
from walkassist_ros.bag.reader import message_class

#: The walker's types and the ones replay reads besides (parameter events).
TYPES = sorted({t for _, t in WALKER_TYPES} | {'rcl_interfaces/msg/ParameterEvent', 'sensor_msgs/msg/Imu'})
_INTS = {'int8': (-128, 127), 'uint8': (0, 255), 'int16': (-2**15, 2**15 - 1), 'uint16': (0, 2**16 - 1),
         'int32': (-2**31, 2**31 - 1), 'uint32': (0, 2**32 - 1), 'int64': (-2**63, 2**63 - 1),
         'uint64': (0, 2**64 - 1)}
_TEXT = ['', 'a', 'base_link', 'wheel_right', 'Gehhilfe äöü', '歩行', 'x' * 37]


def random_value(t: Any, rng: random.Random) -> Any:
    """A random value of rosidl type ``t`` as rclpy holds it."""
    from rosidl_parser import definition as d

    from walkassist_ros.bag.decode import message_class as nested

    if isinstance(t, d.BasicType):
        if t.typename in ('float', 'double'):
            v = rng.choice([0.0, -0.0, 1.5, -1e300 if t.typename == 'double' else -3.0e38, rng.uniform(-1e3, 1e3)])
            return float(np.float32(v)) if t.typename == 'float' else v
        if t.typename in _INTS:
            return rng.randint(*_INTS[t.typename])
        if t.typename == 'boolean':
            return rng.random() < 0.5
        if t.typename == 'octet':
            return bytes([rng.randrange(256)])
    if isinstance(t, (d.UnboundedString, d.BoundedString)):
        return rng.choice(_TEXT)
    if isinstance(t, d.NamespacedType):
        return random_message(nested(t), rng)
    if isinstance(t, d.AbstractNestedType):
        n = t.size if isinstance(t, d.Array) else rng.randrange(4)
        return [random_value(t.value_type, rng) for _ in range(n)]
    msg = f'no random value for {t!r}'
    raise AssertionError(msg)


def random_message(cls: type, rng: random.Random) -> Any:
    """An object of ``cls`` with random fields (set through rclpy's setters)."""
    msg = cls()
    for name, t in zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES):
        setattr(msg, name, random_value(t, rng))
    return msg


def same_representation(a: Any, b: Any) -> None:
    """Equal values held in the same Python types (array typecodes, numpy dtypes), recursively."""
    assert type(a) is type(b), (type(a), type(b))
    if hasattr(type(a), 'get_fields_and_field_types'):
        assert a._check_fields == b._check_fields
        for name in type(a).get_fields_and_field_types():
            same_representation(getattr(a, name), getattr(b, name))
    elif isinstance(a, array.array):
        assert a.typecode == b.typecode and a == b
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
        assert a.flags.writeable and b.flags.writeable
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            same_representation(x, y)
    else:
        assert a == b or (a != a and b != b)


@pytest.mark.parametrize('msgtype', TYPES)
def test_walker_types_have_fast_paths(msgtype: str) -> None:
    """Every type the walker records is decoded and encoded by the generated code, not by the fallback."""
    cls = message_class(msgtype)
    assert fast_decoder(cls) is not None
    assert fast_encoder(cls) is not None


@pytest.mark.parametrize('msgtype', TYPES)
def test_decoder_equals_rclpy(msgtype: str) -> None:
    """Decoding gives what deserialize_message gives, in the same representation, for samples and random values."""
    from rclpy.serialization import deserialize_message, serialize_message

    cls = message_class(msgtype)
    decode = message_decoder(cls)
    rng = random.Random(msgtype)
    samples = [make_message(msgtype, i) for i in range(4)] if msgtype in {t for _, t in WALKER_TYPES} else []
    for msg in samples + [random_message(cls, rng) for _ in range(60)]:
        data = serialize_message(msg)
        ours = decode(data)
        same_representation(ours, deserialize_message(data, cls))
        assert ours == msg


@pytest.mark.parametrize('msgtype', TYPES)
def test_encoder_equals_canonical_rclpy(msgtype: str) -> None:
    """Encoding gives canonical(serialize_message(msg)) byte for byte, and decodes back to the message."""
    from rclpy.serialization import serialize_message

    cls = message_class(msgtype)
    encode, decode = canonical_encoder(cls), message_decoder(cls)
    rng = random.Random(f'{msgtype} encode')
    for msg in [cls(), *(random_message(cls, rng) for _ in range(60))]:
        data = encode(msg)
        assert data == canonical(serialize_message(msg), msgtype)
        assert decode(data) == msg


def test_decoded_messages_are_independent() -> None:
    """Decoded arrays own their memory: changing one does not change the data or another message."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.orientation_covariance[0] = 2.0
    data = serialize_message(msg)
    decode = message_decoder(Imu)
    a, b = decode(data), decode(data)
    a.orientation_covariance[0] = 5.0
    assert b.orientation_covariance[0] == 2.0
    assert decode(data).orientation_covariance[0] == 2.0


def test_truncated_data_is_a_reader_error() -> None:
    """Every cut of a message's data short of its end is refused with the type named."""
    from rclpy.serialization import serialize_message

    decode = message_decoder(message_class('sensor_msgs/msg/JointState'))
    data = canonical(serialize_message(make_message('sensor_msgs/msg/JointState', 1)), 'sensor_msgs/msg/JointState')
    for n in range(len(data)):
        with pytest.raises(ReaderError, match='JointState: (not CDR|CDR data truncated|corrupt CDR)'):
            decode(data[:n])


def test_mutated_data_gives_a_message_or_a_reader_error() -> None:
    """Random byte flips never raise anything but ReaderError (5,000 mutations of each input type)."""
    from rclpy.serialization import serialize_message

    rng = random.Random(7)
    for msgtype in ('sensor_msgs/msg/JointState', 'sensor_msgs/msg/Imu', 'geometry_msgs/msg/WrenchStamped'):
        cls = message_class(msgtype)
        decode = message_decoder(cls)
        base = bytearray(serialize_message(make_message(msgtype, 3)))
        for _ in range(5000):
            data = bytearray(base)
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(len(data))] = rng.randrange(256)
            try:
                assert isinstance(decode(bytes(data)), cls)
            except ReaderError:
                pass


def test_big_endian_data_goes_to_rclpy() -> None:
    """Big-endian CDR (not written by rclpy, allowed by the format) is decoded by rclpy's deserializer."""
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    data = b'\x00\x00\x00\x00' + (7).to_bytes(4, 'big') + (250).to_bytes(4, 'big')
    msg = message_decoder(Clock)(data)
    assert (msg.clock.sec, msg.clock.nanosec) == (7, 250)
    assert msg == deserialize_message(data, Clock)


def test_encoder_refuses_what_cdr_cannot_carry() -> None:
    """A value of the wrong type (neither path takes it) or the wrong message class is a WriterError."""
    from sensor_msgs.msg import Imu, JointState

    msg = JointState()
    msg.header.frame_id = 5  # a string field: rclpy's setter does not check (check_fields off)
    with pytest.raises(WriterError, match='JointState: cannot serialize'):
        canonical_encoder(JointState)(msg)
    with pytest.raises(WriterError, match='cannot serialize a Imu'):
        canonical_encoder(JointState)(Imu())


#: Interface packages of ROS 2 beside the walker's: every message type of them is encoded too.
_PACKAGES = ['action_msgs', 'builtin_interfaces', 'diagnostic_msgs', 'geometry_msgs', 'lifecycle_msgs', 'nav_msgs',
             'rcl_interfaces', 'rosgraph_msgs', 'sensor_msgs', 'shape_msgs', 'std_msgs', 'stereo_msgs',
             'trajectory_msgs', 'unique_identifier_msgs', 'visualization_msgs']
#: Types whose CDR the canonical walk (bag/cdr.py) does not follow (it refuses it or does not end): read back.
_NOT_WALKED = {'rcl_interfaces/msg/ParameterEventDescriptors'}


@pytest.mark.parametrize('package', _PACKAGES)
def test_encoder_equals_canonical_rclpy_for_every_message_type(package: str) -> None:
    """Every message type of ``package`` (empty, booleans, octets, fixed arrays, nested sequences) byte for byte."""
    from rclpy.serialization import deserialize_message, serialize_message

    module = pytest.importorskip(f'{package}.msg')
    classes = [c for c in vars(module).values() if isinstance(c, type) and hasattr(c, 'SLOT_TYPES')]
    assert classes
    for cls in sorted(classes, key=lambda c: c.__name__):
        msgtype = f'{package}/msg/{cls.__name__}'
        encode = fast_encoder(cls)
        assert encode is not None, msgtype
        rng = random.Random(msgtype)
        for msg in [cls(), *(random_message(cls, rng) for _ in range(4))]:
            try:
                data = serialize_message(msg)
            except Exception:  # noqa: BLE001 - a random sequence beyond its bound: rclpy refuses, not compared
                continue
            if msgtype in _NOT_WALKED:
                assert deserialize_message(encode(msg), cls) == msg, msgtype
                continue
            assert encode(msg) == canonical(data, msgtype), msgtype
