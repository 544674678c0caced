"""The controller's 200 Hz inputs read straight from their CDR: the fields it uses, no message objects.

mpc_controller subscribes user_force, imu and wheel_states raw (the bytes DDS delivered).
Building rclpy message objects of them (even with bag/decode.py's generated decoder) is
most of what reading costs, and the callbacks use a few fields: each parser here reads
those fields of little-endian CDR with ``struct``, in the layout bag/decode.py reads (the
same values, sequences of numbers as tuples: tests hold the two equal on random and mutated
data), and returns them as a tuple, or None for anything else (big-endian CDR, data cut short or malformed), which the
node then decodes in full (bag/decode.py) to take it or to refuse it with the decoder's reason.

The stamps are real builtin_interfaces/Time objects (they go into the published commands).
"""

from __future__ import annotations

import struct

from collections.abc import Callable
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import Imu, JointState

from walkassist_ros.bag.decode import message_decoder

from walkassist_ros.nodes.topics import WHEEL_NAMES

__all__ = ['PARSERS', 'ForceFields', 'ImuFields', 'WheelFields', 'fields_decoder', 'parse_imu', 'parse_wheel_states',
           'parse_wrench']

#: (stamp, force x, y, z [N]) of a geometry_msgs/WrenchStamped.
ForceFields = tuple[TimeMsg, float, float, float]
#: (stamp, specific force x, y, z [m/s^2], yaw rate [rad/s], angular_velocity_covariance[0]) of a sensor_msgs/Imu.
ImuFields = tuple[TimeMsg, float, float, float, float, float]
#: (stamp, names, position [rad], velocity [rad/s], effort [N m]) of a sensor_msgs/JointState (names: the
#: topics.WHEEL_NAMES tuple itself when they are those).
WheelFields = tuple[TimeMsg, list[str] | tuple[str, ...], tuple[float, ...], tuple[float, ...], tuple[float, ...]]

_HEAD = struct.Struct('<iII').unpack_from  # stamp sec, nanosec, frame_id length (bytes with its NUL)
_U32 = struct.Struct('<I').unpack_from
_FORCE = struct.Struct('<3d').unpack_from
_D2 = struct.Struct('<2d').unpack_from
#: Imu after its header: orientation (4), its covariance (9), angular_velocity (3), its covariance (9),
#: linear_acceleration (3): the fields up to the ones used (the covariance after them is not read).
_IMU = struct.Struct('<28d').unpack_from
_IMU_SIZE = 37 * 8  # the whole fixed part, linear_acceleration_covariance included
#: The CDR of the usual wheel names (topics.WHEEL_NAMES): the count and first name, then the second
#: (after the padding to 4, whose bytes are not defined).
_FIRST = struct.pack('<II', 2, len(WHEEL_NAMES[0]) + 1) + WHEEL_NAMES[0].encode() + b'\0'
_FIRST_LEN = len(_FIRST)
_SECOND = struct.pack('<I', len(WHEEL_NAMES[1]) + 1) + WHEEL_NAMES[1].encode() + b'\0'
_SECOND_LEN = len(_SECOND)
_NEW = object.__new__
_CHECK_FIELDS = bool(TimeMsg()._check_fields)


def _stamp(sec: int, nanosec: int) -> TimeMsg:
    """A builtin_interfaces/Time as bag/decode.py builds it (its slots filled, no setters)."""
    t = _NEW(TimeMsg)
    t._check_fields = _CHECK_FIELDS
    t._sec = sec
    t._nanosec = nanosec
    return t


def _after_header(data: bytes) -> tuple[TimeMsg, int] | None:
    """(stamp, CDR offset after frame_id) of a message that starts with std_msgs/Header, or None."""
    if len(data) < 16 or data[0] != 0 or data[1] != 1:
        return None  # not little-endian CDR (or too short for a header): the full decoder decides
    sec, nanosec, n = _HEAD(data, 4)
    if n > 1:
        try:
            data[16:15 + n].decode()  # frame_id is not read, but it must be text, as the decoder requires
        except UnicodeDecodeError:
            return None
    return _stamp(sec, nanosec), 16 + n


def parse_wrench(data: bytes) -> ForceFields | None:
    """(stamp, f_x, f_y, f_z [N]) of CDR geometry_msgs/WrenchStamped ``data``, or None (see the module doc)."""
    head = _after_header(data)
    if head is None:
        return None
    stamp, p = head
    p += (4 - p) & 7  # align 8 (CDR offsets count from the end of the 4-byte encapsulation)
    if p + 48 > len(data):
        return None
    fx, fy, fz = _FORCE(data, p)
    return stamp, fx, fy, fz


def parse_imu(data: bytes) -> ImuFields | None:
    """(stamp, f_x, f_y, f_z [m/s^2], omega_z [rad/s], angular_velocity_covariance[0]) of CDR sensor_msgs/Imu."""
    head = _after_header(data)
    if head is None:
        return None
    stamp, p = head
    p += (4 - p) & 7
    if p + _IMU_SIZE > len(data):
        return None
    v = _IMU(data, p)
    return stamp, v[25], v[26], v[27], v[15], v[16]


def parse_wheel_states(data: bytes) -> WheelFields | None:
    """(stamp, names, position [rad], velocity [rad/s], effort [N m]) of CDR sensor_msgs/JointState, or None."""
    head = _after_header(data)
    if head is None:
        return None
    stamp, p = head
    size = len(data)
    try:
        p += (-p) & 3
        q = p + _FIRST_LEN
        q += (-q) & 3
        if data[p:p + _FIRST_LEN] == _FIRST and data[q:q + _SECOND_LEN] == _SECOND:
            names: list[str] | tuple[str, ...] = WHEEL_NAMES  # the usual names, compared as bytes
            p = q + _SECOND_LEN
        else:
            count, = _U32(data, p)
            p += 4
            if count > size:
                return None
            names = []
            for _ in range(count):
                p += (-p) & 3
                n, = _U32(data, p)
                names.append(str(data[p + 4:p + 3 + n], 'utf-8') if n else '')
                p += 4 + n
        seqs = []
        for _ in range(3):  # position, velocity, effort: sequence<float64>
            p += (-p) & 3
            n, = _U32(data, p)
            p += 4
            if n:  # no alignment after an empty sequence's length (as Fast CDR writes it, bag/decode.py)
                p += (4 - p) & 7
            end = p + 8 * n
            if end > size:
                return None
            seqs.append(_D2(data, p) if n == 2 else struct.unpack_from(f'<{n}d', data, p))
            p = end
    except (struct.error, UnicodeDecodeError):
        return None
    return stamp, names, seqs[0], seqs[1], seqs[2]


#: Message class -> its parser (what mpc_controller's raw subscriptions take).
PARSERS: dict[type, Callable[[bytes], Any]] = {WrenchStamped: parse_wrench, Imu: parse_imu,
                                               JointState: parse_wheel_states}


def fields_decoder(cls: type) -> Callable[[bytes], Any]:
    """``f(data)``: the fields tuple of ``cls``'s parser, else the whole message (bag/decode.py; ReaderError: not CDR).

    What the controller's raw subscription does with the data, done ahead by a caller that
    hands it the result (the replay: a tuple goes to the fields, a message to the message's callback).
    """
    parse, decode = PARSERS[cls], message_decoder(cls)

    def fields(data: bytes) -> Any:
        parsed = parse(data)
        return parsed if parsed is not None else decode(data)
    return fields
