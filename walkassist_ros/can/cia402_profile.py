"""The CiA 402 drive profile as the master uses it: objects, controlword and statusword, states, units, EDS.

The state machine's coding (statusword mask and value per state, the controlword that moves
a drive one transition toward Operation Enabled or Quick Stop Active) is CiA 402's table of
device control commands; the units convert the drive's integers (per mille of the rated
torque 0x6076, encoder increments, velocity units) to SI at the wheel (N m, rad, rad/s).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

from walkassist_ros.can.errors import EdsError
from walkassist_ros.can.protocol import default_dbc

__all__ = ['ABORT_QUICK_STOP', 'CONTROLWORD', 'CST', 'PROFILE_TORQUE', 'REQUIRED_OBJECTS', 'STATUSWORD', 'State',
           'Units', 'controlword_toward', 'default_eds', 'emcy_text', 'load_eds', 'state_of']

# CiA 301 objects
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017
ERROR_BEHAVIOUR = 0x1029
RPDO1_COMM, RPDO1_MAP = 0x1400, 0x1600
TPDO1_COMM, TPDO2_COMM, TPDO1_MAP, TPDO2_MAP = 0x1800, 0x1801, 0x1A00, 0x1A01
# CiA 402 objects
ABORT_CONNECTION = 0x6007
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
MODES = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
VELOCITY_ACTUAL = 0x606C
TARGET_TORQUE = 0x6071
RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
TORQUE_SLOPE = 0x6087
SUPPORTED_MODES = 0x6502

#: What the master needs of an EDS (index: name).
REQUIRED_OBJECTS: dict[int, str] = {
    DEVICE_TYPE: 'device type', PRODUCER_HEARTBEAT: 'producer heartbeat time',
    CONSUMER_HEARTBEAT: 'consumer heartbeat time', RPDO1_COMM: 'RPDO1 communication', RPDO1_MAP: 'RPDO1 mapping',
    TPDO1_COMM: 'TPDO1 communication', TPDO2_COMM: 'TPDO2 communication', TPDO1_MAP: 'TPDO1 mapping',
    TPDO2_MAP: 'TPDO2 mapping', ABORT_CONNECTION: 'abort connection option code', CONTROLWORD: 'controlword',
    STATUSWORD: 'statusword', QUICK_STOP_OPTION: 'quick stop option code', MODES: 'modes of operation',
    MODES_DISPLAY: 'modes of operation display', POSITION_ACTUAL: 'position actual value',
    VELOCITY_ACTUAL: 'velocity actual value', TARGET_TORQUE: 'target torque', RATED_TORQUE: 'motor rated torque',
    TORQUE_ACTUAL: 'torque actual value', SUPPORTED_MODES: 'supported drive modes',
}

#: Modes of operation.
PROFILE_TORQUE = 4
CST = 10
#: 0x6007 value: quick stop when the connection to the master is lost.
ABORT_QUICK_STOP = 3
#: Bits of 0x6502 (supported drive modes).
_SUPPORTS = {CST: 1 << 9, PROFILE_TORQUE: 1 << 3}

# Controlword commands (CiA 402 table of device control commands)
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080

# Statusword bits
SW_FAULT = 1 << 3
SW_WARNING = 1 << 7
SW_INTERNAL_LIMIT = 1 << 11

#: NMT states in a heartbeat.
NMT_BOOTUP, NMT_STOPPED, NMT_OPERATIONAL, NMT_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
_NMT_NAMES = {NMT_BOOTUP: 'boot-up', NMT_STOPPED: 'stopped', NMT_OPERATIONAL: 'operational',
              NMT_PRE_OPERATIONAL: 'pre-operational'}

_PDO_RX = struct.Struct('<Hh')     # RPDO1: controlword, target torque
_PDO_TX1 = struct.Struct('<Hhb')   # TPDO1: statusword, torque actual, mode display
_PDO_TX2 = struct.Struct('<ii')    # TPDO2: position actual, velocity actual
#: (index, bits) mapped into each PDO, in order.
RPDO1_LAYOUT = ((CONTROLWORD, 16), (TARGET_TORQUE, 16))
TPDO1_LAYOUT = ((STATUSWORD, 16), (TORQUE_ACTUAL, 16), (MODES_DISPLAY, 8))
TPDO2_LAYOUT = ((POSITION_ACTUAL, 32), (VELOCITY_ACTUAL, 32))


class State(Enum):
    """The states of the CiA 402 drive state machine."""

    NOT_READY_TO_SWITCH_ON = 'not ready to switch on'
    SWITCH_ON_DISABLED = 'switch on disabled'
    READY_TO_SWITCH_ON = 'ready to switch on'
    SWITCHED_ON = 'switched on'
    OPERATION_ENABLED = 'operation enabled'
    QUICK_STOP_ACTIVE = 'quick stop active'
    FAULT_REACTION_ACTIVE = 'fault reaction active'
    FAULT = 'fault'


# (mask, value, state), CiA 402 statusword coding
_STATES = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)


def state_of(statusword: int) -> State | None:
    """The state a statusword says, or None for a bit pattern CiA 402 does not define."""
    for mask, value, state in _STATES:
        if statusword & mask == value:
            return state
    return None


#: The controlword that keeps a state where it is (nothing to do).
_STAY = {
    State.SWITCH_ON_DISABLED: CW_DISABLE_VOLTAGE, State.READY_TO_SWITCH_ON: CW_SHUTDOWN,
    State.SWITCHED_ON: CW_SWITCH_ON, State.OPERATION_ENABLED: CW_ENABLE_OPERATION,
    State.QUICK_STOP_ACTIVE: CW_QUICK_STOP,
}


def controlword_toward(state: State | None, enable: bool, quick_stop_option: int = 6) -> tuple[int, State | None]:
    """The controlword one transition toward Operation Enabled (``enable``) or the hold, and the state it leads to.

    The hold is Quick Stop Active from Operation Enabled (quick stop, then the holding
    brake); from the other states, which apply no torque, the drive stays where it is.
    From Quick Stop Active, enable goes straight to Operation Enabled (transition 16)
    when the quick-stop option keeps the drive there (5..8), else through Switch On
    Disabled. The second value is the state expected after the transition (None: stay,
    or the drive moves by itself: Not Ready to Switch On, Fault Reaction Active, Fault).
    """
    if state is None or state in (State.NOT_READY_TO_SWITCH_ON, State.FAULT_REACTION_ACTIVE, State.FAULT):
        return CW_DISABLE_VOLTAGE, None
    if not enable:
        if state == State.OPERATION_ENABLED:
            return CW_QUICK_STOP, State.QUICK_STOP_ACTIVE
        return _STAY[state], None
    if state == State.SWITCH_ON_DISABLED:
        return CW_SHUTDOWN, State.READY_TO_SWITCH_ON
    if state == State.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON, State.SWITCHED_ON
    if state == State.SWITCHED_ON:
        return CW_ENABLE_OPERATION, State.OPERATION_ENABLED
    if state == State.QUICK_STOP_ACTIVE:
        if 5 <= quick_stop_option <= 8:
            return CW_ENABLE_OPERATION, State.OPERATION_ENABLED
        return CW_DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED
    return CW_ENABLE_OPERATION, None  # operation enabled


def default_eds() -> Path:
    """The package's minimal CiA 402 EDS (config/cia402_drive.eds), source tree or installed share/."""
    return default_dbc().with_name('cia402_drive.eds')


def load_eds(path: str | Path, node_id: int) -> Any:
    """The object dictionary of ``path`` for ``node_id``; EdsError if unreadable or lacking a needed object."""
    import canopen

    p = Path(path)
    if not p.is_file():
        msg = f'EDS file {p} does not exist'
        raise EdsError(msg)
    try:
        od = canopen.import_od(str(p), node_id)
    except Exception as exc:  # noqa: BLE001 - configparser, ValueError, KeyError, ... of a broken file
        msg = f'cannot read the EDS file {p}: {type(exc).__name__}: {exc}'
        raise EdsError(msg) from exc
    missing = [f'0x{i:04X} ({name})' for i, name in REQUIRED_OBJECTS.items() if i not in od]
    if missing:
        msg = f'EDS file {p} lacks objects a CiA 402 wheel drive needs: {", ".join(missing)}'
        raise EdsError(msg)
    return od


@dataclass(frozen=True)
class Units:
    """The drive's units against the wheel's SI units (see the module doc)."""

    #: Encoder increments per motor revolution (0x6064).
    counts_per_rev: int = 2048
    #: Motor revolutions per wheel revolution.
    gear_ratio: float = 20.0
    #: Motor rpm per unit of 0x606C (1: rpm).
    velocity_unit: float = 1.0
    #: N m per unit of the rated torque 0x6076 (CiA 402: mN m, 1e-3; a drive that counts in uN m: 1e-6).
    rated_torque_unit: float = 1e-3

    def position(self, counts: int) -> float:
        """Wheel angle [rad] of ``counts`` motor increments."""
        return counts * 2.0 * math.pi / (self.counts_per_rev * self.gear_ratio)

    def counts(self, angle: float) -> int:
        """Motor increments (floor) of a wheel angle [rad]."""
        return math.floor(angle * self.counts_per_rev * self.gear_ratio / (2.0 * math.pi) + 1e-6)

    def velocity(self, raw: int | float) -> float:
        """Wheel speed [rad/s] of a 0x606C value."""
        return raw * self.velocity_unit * 2.0 * math.pi / 60.0 / self.gear_ratio

    def velocity_raw(self, speed: float) -> int:
        """The 0x606C value (rounded) of a wheel speed [rad/s]."""
        return round(speed * self.gear_ratio * 60.0 / (2.0 * math.pi * self.velocity_unit))

    def torque(self, permille: int | float, rated: float) -> float:
        """Wheel torque [N m] of ``permille`` of the rated motor torque ``rated`` [units of 0x6076]."""
        return permille * 1e-3 * rated * self.rated_torque_unit * self.gear_ratio

    def permille(self, torque: float, rated: float) -> float:
        """Per mille of the rated motor torque ``rated`` [units of 0x6076] (unrounded) of a wheel torque [N m]."""
        return torque / (1e-3 * rated * self.rated_torque_unit * self.gear_ratio)


def emcy_text(code: int) -> str:
    """The CiA 301 error class of an EMCY code."""
    classes = {0x1: 'generic', 0x2: 'current', 0x3: 'voltage', 0x4: 'temperature', 0x5: 'device hardware',
               0x6: 'device software', 0x7: 'additional modules', 0x8: 'monitoring / communication',
               0x9: 'external', 0xF: 'additional functions', 0xFF: 'device specific'}
    if code >> 8 == 0xFF:
        return 'device specific'
    return classes.get(code >> 12, 'unknown class')
