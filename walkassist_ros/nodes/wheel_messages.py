"""The wheel topics' messages: ``wheel_torque_cmd`` built and checked, ``wheel_states`` built.

``wheel_torque_cmd`` (sensor_msgs/JointState): effort [N m] per wheel by name (topics.WHEEL_NAMES,
any order); a 2-entry ``position`` asks for the holding brake. ``wheel_states``: position [rad],
velocity [rad/s], effort [N m] per wheel. Used by wheel_drives and mock_hardware (which checks
commands as wheel_drives does) and by the test rigs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from builtin_interfaces.msg import Time as TimeMsg
from sensor_msgs.msg import JointState

from walkassist_ros.nodes import topics
from walkassist_ros.nodes.checks import to_sec, to_time_msg
from walkassist_ros.sim.devices import WheelSample

__all__ = ['TorqueRequest', 'joint_state_message', 'parse_torque_command', 'torque_command']

_NAMES = list(topics.WHEEL_NAMES)


@dataclass(frozen=True, slots=True)
class TorqueRequest:
    """A checked torque command: tau_r, tau_l [N m], holding brake wanted, stamp [s]."""

    tau_r: float
    tau_l: float
    hold: bool
    stamp: float


def torque_command(stamp: TimeMsg | float, tau_r: float, tau_l: float, hold: bool = False) -> JointState:
    """The ``wheel_torque_cmd`` message: efforts [N m] by wheel name; ``hold`` asks for the holding brake.

    The holding brake is signalled by a 2-entry ``position`` (zeros: no target angle is implied).
    """
    msg = JointState()
    msg.header.stamp = stamp if isinstance(stamp, TimeMsg) else to_time_msg(stamp)
    msg.name = list(topics.WHEEL_NAMES)
    msg.effort = [float(tau_r), float(tau_l)]
    msg.position = [0.0, 0.0] if hold else []
    return msg


def parse_torque_command(msg: JointState) -> TorqueRequest | str:
    """Check a ``wheel_torque_cmd``: a :class:`TorqueRequest`, or the reason it is refused.

    Both wheel names must be present (in any order), with one finite effort each;
    ``position`` is empty (torque) or has one entry per name (holding brake).
    """
    names = msg.name
    effort = msg.effort
    if names == _NAMES and len(effort) == 2 and len(msg.position) in (0, 2):  # the usual command, checked at once
        tau_r, tau_l = float(effort[0]), float(effort[1])
        if math.isfinite(tau_r) and math.isfinite(tau_l):
            return TorqueRequest(tau_r, tau_l, len(msg.position) > 0, to_sec(msg.header.stamp))
    names = list(names)
    effort = list(effort)
    if len(effort) != len(names):
        return f'{len(effort)} efforts for {len(names)} names'
    if len(set(names)) != len(names):
        return f'duplicate joint names {names}'
    index = {}
    for wheel in topics.WHEEL_NAMES:
        if wheel not in names:
            return f'joint {wheel} missing (names {names})'
        index[wheel] = names.index(wheel)
    if len(msg.position) not in (0, len(names)):
        return f'position must be empty (torque) or have {len(names)} entries (hold), got {len(msg.position)}'
    tau = [float(effort[index[w]]) for w in topics.WHEEL_NAMES]
    for wheel, value in zip(topics.WHEEL_NAMES, tau):
        if not math.isfinite(value):
            return f'effort of {wheel} is not finite ({value!r})'
    return TorqueRequest(tau[0], tau[1], len(msg.position) > 0, to_sec(msg.header.stamp))


def joint_state_message(sample: WheelSample, stamp: TimeMsg) -> JointState:
    """The ``wheel_states`` message of a drive sample (no checks)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(topics.WHEEL_NAMES)
    msg.position = [float(v) for v in sample.position]
    msg.velocity = [float(v) for v in sample.velocity]
    msg.effort = [float(v) for v in sample.effort]
    return msg
