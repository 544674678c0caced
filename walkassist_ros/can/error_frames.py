"""SocketCAN error frames (linux/can/error.h): making one, and reading what it reports; CANopen's ids.

python-can's ``bus.state`` is not reliable on socketcan, so the driver reads bus faults
from the error frames themselves: bus-off and error passive are ERROR, the other bus
errors WARN, a restart or a return to error active clears them.
"""

from __future__ import annotations

import can

from walkassist_ros.can.faults import Level

__all__ = ['classify_error_frame', 'error_frame', 'is_canopen_id']

# SocketCAN error frame classes (linux/can/error.h), in the arbitration id.
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
# Controller status, data[1] when CAN_ERR_CRTL is set.
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


def error_frame(*, bus_off: bool = False, passive: bool = False, warning: bool = False,
                protocol: bool = False, ack: bool = False, restarted: bool = False,
                active: bool = False) -> can.Message:
    """A SocketCAN-style error frame (class bits in the id, controller status in data[1])."""
    cls = 0
    ctrl = 0
    if bus_off:
        cls |= CAN_ERR_BUSOFF
    if passive:
        cls |= CAN_ERR_CRTL
        ctrl |= CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
    if warning:
        cls |= CAN_ERR_CRTL
        ctrl |= CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING
    if active:
        cls |= CAN_ERR_CRTL
        ctrl |= CAN_ERR_CRTL_ACTIVE
    if protocol:
        cls |= CAN_ERR_PROT
    if ack:
        cls |= CAN_ERR_ACK
    if restarted:
        cls |= CAN_ERR_RESTARTED
    data = bytearray(8)
    data[1] = ctrl
    return can.Message(arbitration_id=cls, is_error_frame=True, is_extended_id=False, dlc=8, data=bytes(data))


def classify_error_frame(msg: can.Message) -> list[tuple[str, Level, str]]:
    """(kind, level, description) of the conditions an error frame reports.

    kind is ``bus_off`` or ``error_passive`` (ERROR), ``bus_error`` (WARN:
    error warning, protocol, ACK, lost arbitration, transceiver, overflow,
    timeout), or ``restarted`` / ``error_active`` (OK: the controller
    recovered; not a condition).
    """
    cls = msg.arbitration_id
    d = bytes(msg.data) + bytes(8)
    ctrl = d[1] if cls & CAN_ERR_CRTL else 0
    out: list[tuple[str, Level, str]] = []
    if cls & CAN_ERR_BUSOFF:
        out.append(('bus_off', Level.ERROR, 'bus-off: the CAN controller left the bus'))
    if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
        out.append(('error_passive', Level.ERROR, f'error passive (controller status 0x{ctrl:02X})'))
    parts = []
    if ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
        parts.append('error warning')
    if ctrl & (CAN_ERR_CRTL_RX_OVERFLOW | CAN_ERR_CRTL_TX_OVERFLOW):
        parts.append('controller buffer overflow')
    for bit, name in ((CAN_ERR_TX_TIMEOUT, 'TX timeout'), (CAN_ERR_LOSTARB, 'lost arbitration'),
                      (CAN_ERR_PROT, 'protocol violation'), (CAN_ERR_TRX, 'transceiver'),
                      (CAN_ERR_ACK, 'no ACK'), (CAN_ERR_BUSERROR, 'bus error')):
        if cls & bit:
            parts.append(name)
    if parts:
        out.append(('bus_error', Level.WARN, 'error frame: ' + ', '.join(parts)))
    if cls & CAN_ERR_RESTARTED:
        out.append(('restarted', Level.OK, 'controller restarted'))
    if ctrl & CAN_ERR_CRTL_ACTIVE:
        out.append(('error_active', Level.OK, 'controller back to error active'))
    if not out:
        out.append(('bus_error', Level.WARN, f'error frame with class 0x{cls:X}'))
    return out


def is_canopen_id(can_id: int, extended: bool = False) -> bool:
    """Whether a standard id belongs to CANopen's predefined connection set (NMT, SYNC, EMCY, TIME, PDO, SDO, ...)."""
    if extended:
        return False
    return (can_id in (0x000, 0x080, 0x100, 0x7E4, 0x7E5) or 0x081 <= can_id <= 0x0FF or 0x181 <= can_id <= 0x67F
            or 0x701 <= can_id <= 0x77F)
