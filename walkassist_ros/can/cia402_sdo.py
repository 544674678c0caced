"""The bring-up of one CiA 402 drive by SDO: checked reads and writes, PDO maps read back, then NMT start.

Bring-up (on a worker thread of the master, never in the receive thread: SDO
blocks): NMT pre-operational; device type 0x1000 must name profile 402; the
mode is cyclic synchronous torque (10) if 0x6502 supports it, else profile
torque (4) with the torque slope 0x6087; the safe reactions are written and
read back: abort connection option 0x6007 = 3 (quick stop) and the quick-stop
option 0x605A (1..8; 0 would let the wheel coast and is refused); the
heartbeat producer 0x1017 and the consumer of the master's heartbeat 0x1016;
the error behaviour 0x1029 (no NMT change, so that the drive keeps reporting);
PDOs: RPDO1 = controlword 0x6040 + target torque 0x6071, synchronous, with its
event timer as the drive's deadline (``rpdo_deadline``); TPDO1 = statusword
0x6041 + torque actual 0x6077 + mode display 0x6061, TPDO2 = position actual
0x6064 + velocity actual 0x606C, both synchronous (every SYNC); then NMT
start. The rated torque 0x6076 [mN m] is read for the unit conversion.
Every failure is a :class:`~walkassist_ros.can.errors.BringUpError` with the reason.
"""

from __future__ import annotations

from typing import Any

import canopen

from walkassist_ros.can.cia402_config import Cia402Config
from walkassist_ros.can.cia402_profile import (
    _SUPPORTS,
    ABORT_CONNECTION,
    ABORT_QUICK_STOP,
    CONSUMER_HEARTBEAT,
    CST,
    DEVICE_TYPE,
    ERROR_BEHAVIOUR,
    MODES,
    MODES_DISPLAY,
    PRODUCER_HEARTBEAT,
    PROFILE_TORQUE,
    QUICK_STOP_OPTION,
    RATED_TORQUE,
    RPDO1_COMM,
    RPDO1_LAYOUT,
    RPDO1_MAP,
    SUPPORTED_MODES,
    TORQUE_SLOPE,
    TPDO1_COMM,
    TPDO1_LAYOUT,
    TPDO1_MAP,
    TPDO2_COMM,
    TPDO2_LAYOUT,
    TPDO2_MAP,
)
from walkassist_ros.can.errors import BringUpError

__all__ = ['SdoClient', 'bring_up']


class SdoClient:
    """SDO reads and checked writes of one remote node, and its PDO maps; every failure a BringUpError."""

    def __init__(self, node: Any, node_id: int) -> None:
        """Talk to ``node`` (a ``canopen.RemoteNode``) with node id ``node_id``."""
        self.node = node
        self.node_id = node_id

    def read(self, index: int, sub: int | None = None) -> Any:
        """The value of ``index`` (``:sub``)."""
        try:
            var = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
            return var.raw
        except canopen.SdoCommunicationError as exc:
            msg = f'no SDO answer reading 0x{index:04X}{"" if sub is None else f":{sub}"} ({exc}): does node ' \
                  f'{self.node_id} exist on this bus?'
            raise BringUpError(msg) from exc
        except canopen.SdoAbortedError as exc:
            msg = f'the drive refused reading 0x{index:04X}{"" if sub is None else f":{sub}"}: {exc}'
            raise BringUpError(msg) from exc

    def write(self, index: int, sub: int | None, value: int, check: bool = True) -> None:
        """Write ``value``; with ``check`` read it back (a drive that takes it but does not keep it)."""
        try:
            var = self.node.sdo[index] if sub is None else self.node.sdo[index][sub]
            var.raw = value
        except canopen.SdoCommunicationError as exc:
            msg = f'no SDO answer writing 0x{index:04X} ({exc}): does node {self.node_id} exist on this bus?'
            raise BringUpError(msg) from exc
        except canopen.SdoAbortedError as exc:
            msg = f'the drive refused 0x{index:04X}{"" if sub is None else f":{sub}"} = {value}: {exc}'
            raise BringUpError(msg) from exc
        if check:
            back = self.read(index, sub)
            if back != value:
                msg = (f'0x{index:04X}{"" if sub is None else f":{sub}"} reads back {back!r} after writing '
                       f'{value!r}: the drive did not take the setting')
                raise BringUpError(msg)

    def map_pdo(self, pdo: Any, layout: tuple[tuple[int, int], ...], comm: int, mapping: int,
                event_timer: int | None) -> None:
        """Map ``layout`` into a PDO (synchronous, trans_type 1), save it by SDO, read the map back."""
        pdo.clear()
        pdo.cob_id = pdo.predefined_cob_id
        pdo.enabled = True
        pdo.trans_type = 1
        pdo.event_timer = event_timer
        for index, bits in layout:
            pdo.add_variable(index, 0, bits)
        try:
            pdo.save()
        except canopen.SdoCommunicationError as exc:
            msg = f'no SDO answer mapping PDO 0x{comm:04X} ({exc})'
            raise BringUpError(msg) from exc
        except canopen.SdoAbortedError as exc:
            msg = f'the drive refused the PDO map 0x{mapping:04X}: {exc}'
            raise BringUpError(msg) from exc
        n = self.read(mapping, 0)
        got = [self.read(mapping, i + 1) for i in range(n)]
        want = [index << 16 | bits for index, bits in layout]
        if got != want:
            msg = (f'PDO map 0x{mapping:04X} reads back {[hex(v) for v in got]}, expected '
                   f'{[hex(v) for v in want]}')
            raise BringUpError(msg)
        if self.read(comm, 2) != 1:
            msg = f'PDO 0x{comm:04X} is not synchronous after mapping (transmission type not 1)'
            raise BringUpError(msg)
        cob = self.read(comm, 1)
        if cob & 0x80000000 or cob & 0x7FF != pdo.predefined_cob_id:
            msg = f'PDO 0x{comm:04X} COB-ID reads back 0x{cob:X}, expected 0x{pdo.predefined_cob_id:X} enabled'
            raise BringUpError(msg)


def bring_up(node: Any, node_id: int, cfg: Cia402Config) -> tuple[int, int]:
    """Configure one drive by SDO and start it (see the module doc): (mode, rated torque [mN m])."""
    sdo = SdoClient(node, node_id)
    node.nmt.send_command(0x80)  # enter pre-operational: no PDOs while the maps change
    dtype = sdo.read(DEVICE_TYPE)
    if dtype & 0xFFFF != 402:
        msg = f'device type 0x{dtype:08X} is profile {dtype & 0xFFFF}, not CiA 402 (wrong node id or EDS?)'
        raise BringUpError(msg)
    supported = sdo.read(SUPPORTED_MODES)
    if supported & _SUPPORTS[CST]:
        mode = CST
    elif supported & _SUPPORTS[PROFILE_TORQUE]:
        mode = PROFILE_TORQUE
    else:
        msg = f'supported drive modes 0x{supported:08X} offer neither cyclic synchronous nor profile torque'
        raise BringUpError(msg)
    rated = sdo.read(RATED_TORQUE)
    if not rated or rated <= 0:
        msg = f'motor rated torque 0x6076 is {rated!r} mN m: the torque unit would be undefined'
        raise BringUpError(msg)
    sdo.write(MODES, None, mode)
    if mode == PROFILE_TORQUE:
        sdo.write(TORQUE_SLOPE, None, cfg.torque_slope)
    display = sdo.read(MODES_DISPLAY)
    if display != mode:
        msg = f'modes of operation display 0x6061 is {display} after setting mode {mode}'
        raise BringUpError(msg)
    sdo.write(ABORT_CONNECTION, None, ABORT_QUICK_STOP)
    sdo.write(QUICK_STOP_OPTION, None, cfg.quick_stop_option)
    if ERROR_BEHAVIOUR in node.object_dictionary:
        sdo.write(ERROR_BEHAVIOUR, 1, 1)  # communication error: no NMT change, keep reporting
    sdo.write(PRODUCER_HEARTBEAT, None, round(cfg.heartbeat_period * 1e3))
    sdo.write(CONSUMER_HEARTBEAT, 1, cfg.master_id << 16 | round(cfg.master_heartbeat_timeout * 1e3))
    sdo.map_pdo(node.rpdo[1], RPDO1_LAYOUT, RPDO1_COMM, RPDO1_MAP, round(cfg.rpdo_deadline * 1e3))
    if sdo.read(RPDO1_COMM, 5) != round(cfg.rpdo_deadline * 1e3):
        msg = 'RPDO1 event timer (the deadline) does not read back as written'
        raise BringUpError(msg)
    sdo.map_pdo(node.tpdo[1], TPDO1_LAYOUT, TPDO1_COMM, TPDO1_MAP, None)
    sdo.map_pdo(node.tpdo[2], TPDO2_LAYOUT, TPDO2_COMM, TPDO2_MAP, None)
    for pdos, first in ((node.rpdo, 2), (node.tpdo, 3)):
        for n in range(first, len(pdos) + 1):  # the drive's other PDOs off
            m = pdos[n]
            m.clear()
            m.cob_id = m.predefined_cob_id or (0x180 + 0x100 * (n - 1) + node_id)
            m.enabled = False
            try:
                m.save()
            except Exception as exc:  # noqa: BLE001
                msg = f'cannot disable PDO {n}: {exc}'
                raise BringUpError(msg) from exc
    node.nmt.send_command(0x01)  # start: the PDOs run from the next SYNC
    return mode, rated
