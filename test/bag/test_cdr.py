"""Tests of walkassist_ros.bag.cdr: exact CDR lengths agree with rosbags' serializer."""

from __future__ import annotations

import pytest
from bag_samples import WALKER_TYPES, make_message

from walkassist_ros.bag import BagError, cdr_length, trim


@pytest.mark.parametrize('msgtype', sorted({t for _, t in WALKER_TYPES}))
def test_length_matches_rosbags(msgtype: str) -> None:
    """The computed length equals the length of rosbags' re-serialization, for full and empty messages."""
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for i in range(4):
        data = bytes(serialize_message(make_message(msgtype, i)))
        exact = trim(data, msgtype)
        assert len(exact) == cdr_length(data, msgtype) <= len(data)
        assert len(store.serialize_cdr(store.deserialize_cdr(exact, msgtype), msgtype)) == len(exact)


def test_truncated_data_is_an_error() -> None:
    """Data shorter than its fields is refused."""
    with pytest.raises(BagError, match='truncated'):
        cdr_length(b'\x00\x01\x00\x00\x05\x00', 'nav_msgs/msg/Odometry')
    with pytest.raises(BagError, match='unsupported CDR encapsulation'):
        cdr_length(b'\x07\x07\x00\x00', 'rosgraph_msgs/msg/Clock')


@pytest.mark.parametrize('msgtype', sorted({t for _, t in WALKER_TYPES}))
def test_canonical_is_rosbags_serialization_byte_for_byte(msgtype: str) -> None:
    """Canonical CDR (zero padding, exact end) is what rosbags' serializer writes (it zeroes padding too)."""
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    from walkassist_ros.bag.cdr import canonical

    store = get_typestore(Stores.ROS2_JAZZY)
    for i in range(4):
        data = bytes(serialize_message(make_message(msgtype, i)))
        canon = canonical(data, msgtype)
        assert len(canon) == cdr_length(data, msgtype)
        assert canon == bytes(store.serialize_cdr(store.deserialize_cdr(canon, msgtype), msgtype))


@pytest.mark.parametrize('msgtype', ['geometry_msgs/msg/Polygon', 'rcl_interfaces/msg/ParameterEventDescriptors',
                                     'sensor_msgs/msg/JointState'])
def test_a_count_beyond_the_data_is_an_error_at_once(msgtype: str) -> None:
    """A sequence count of 2**32 - 1 in a short message: BagError, not a walk of four billion elements."""
    import signal

    from walkassist_ros.bag.cdr import canonical

    def hung(*_: object) -> None:
        msg = 'the walker is still walking after 30 s'
        raise AssertionError(msg)

    head = b'\x00\x01\x00\x00'
    if msgtype == 'sensor_msgs/msg/JointState':
        head += bytes(8) + b'\x01\x00\x00\x00\x00\x00\x00\x00'  # stamp, an empty frame_id and its padding
    data = head + b'\xff\xff\xff\xff' + bytes(40)  # (Polygon's Point32 and a descriptor's ranges read nothing)
    previous = signal.signal(signal.SIGALRM, hung)  # a watchdog against a hang, not a speed bound
    signal.alarm(30)
    try:
        with pytest.raises(BagError, match='truncated'):
            cdr_length(data, msgtype)
        with pytest.raises(BagError, match='truncated'):
            canonical(data, msgtype)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
