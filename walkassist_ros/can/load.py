"""Bus load at the DBC's frame rates.

Frame length (classical CAN, worst-case bit stuffing, Tindell and Burns):

* standard 11-bit id, n data bytes: ``47 + 8 n + floor((34 + 8 n - 1) / 4)`` bits
  (47 bits of SOF, id, control, CRC, delimiters, ACK, EOF and inter-frame
  space; 34 + 8 n of them are exposed to stuffing, one stuff bit per 4 after
  the first);
* extended 29-bit id: ``67 + 8 n + floor((54 + 8 n - 1) / 4)`` bits.

The load is the sum over frames of bits x rate (rate = 1 / GenMsgCycleTime),
as a share of the bitrate (:func:`cia402_bus_load`: with CiA 402 drives in place of the
DBC ones); ``python -m walkassist_ros.can load`` prints the load table. The cost of encoding
and decoding a frame, and the CiA 402 master's timing, are measured by ``walkassist bench
--only can,cia402`` (walkassist_ros/bench/can.py).
"""

from __future__ import annotations

from typing import Any

from walkassist_ros.can.cia402_config import Cia402Config
from walkassist_ros.can.protocol import FORCE, SLOPE, Protocol

__all__ = ['LOAD_LIMIT', 'bus_load', 'cia402_bus_load', 'frame_bits', 'load_table']

#: The budget: at most this share of the bitrate at the default frame rates.
LOAD_LIMIT = 0.30


def frame_bits(dlc: int, extended: bool = False, stuffing: bool = True) -> int:
    """Bits on the wire of one classical CAN data frame with ``dlc`` bytes, worst-case stuffed."""
    if not (isinstance(dlc, int) and 0 <= dlc <= 8):
        msg = f'classical CAN frames carry 0 to 8 bytes, got {dlc!r}'
        raise ValueError(msg)
    if extended:
        base, exposed = 67 + 8 * dlc, 54 + 8 * dlc
    else:
        base, exposed = 47 + 8 * dlc, 34 + 8 * dlc
    return base + ((exposed - 1) // 4 if stuffing else 0)


def bus_load(protocol: Protocol | None = None, bitrate: int | None = None) -> dict[str, Any]:
    """Per frame: bits, rate [Hz], bit/s; total bit/s and share of ``bitrate`` (default: the DBC's, else 500k)."""
    p = protocol or Protocol.load()
    rate_bps = bitrate or p.bitrate or 500_000
    frames = []
    total = 0.0
    for spec in p.frames:
        if not spec.cycle_time:
            continue
        bits = frame_bits(spec.length, spec.is_extended)
        hz = 1.0 / spec.cycle_time
        frames.append({'frame': spec.name, 'id': f'0x{spec.frame_id:03X}', 'dlc': spec.length,
                       'bits': bits, 'rate_hz': hz, 'bit_per_s': bits * hz})
        total += bits * hz
    return {'bitrate': rate_bps, 'frames': frames, 'bit_per_s': total, 'load': total / rate_bps,
            'limit': LOAD_LIMIT, 'within_limit': total / rate_bps <= LOAD_LIMIT}


def load_table(load: dict[str, Any] | None = None) -> str:
    """The bus load as a Markdown table."""
    d = load or bus_load()
    rows = ['| frame | id | DLC | bits (worst-case stuffed) | rate [Hz] | bit/s |', '|---|---|---|---|---|---|']
    for f in d['frames']:
        rows.append(f"| {f['frame']} | {f['id']} | {f['dlc']} | {f['bits']} | {f['rate_hz']:g} | {f['bit_per_s']:g} |")
    rows.append(f"| **total** | | | | | **{d['bit_per_s']:g}** = {100 * d['load']:.2f} % of {d['bitrate']} bit/s "
                f"(limit {100 * d['limit']:.0f} %) |")
    return '\n'.join(rows)


def cia402_bus_load(config: Any = None, protocol: Protocol | None = None, bitrate: int | None = None) -> dict[str, Any]:
    """The bus load with CiA 402 drives (``drives.protocol: cia402``) at the default (or ``config``'s) rates.

    Frames: SYNC (no data) every ``sync_period``; per drive RPDO1 (controlword, target torque:
    4 bytes), TPDO1 (statusword, torque actual, mode display: 5 bytes) and TPDO2 (position,
    velocity: 8 bytes) every SYNC, its heartbeat (1 byte) every ``heartbeat_period``; the
    master's heartbeat; and the DBC's sensor frames (HandleForce, SlopeSensor), which share the
    bus. SDO (bring-up only) and EMCY (on events) are left out. Same shape as :func:`bus_load`.
    """
    cfg = config or Cia402Config()
    p = protocol or Protocol.load()
    rate_bps = bitrate or p.bitrate or 500_000
    rows: list[tuple[str, int, int, float]] = [('SYNC', 0x080, 0, 1.0 / cfg.sync_period)]
    for dev, nid in zip(('R', 'L'), cfg.node_ids):
        rows += [(f'RPDO1 drive {dev}', 0x200 + nid, 4, 1.0 / cfg.sync_period),
                 (f'TPDO1 drive {dev}', 0x180 + nid, 5, 1.0 / cfg.sync_period),
                 (f'TPDO2 drive {dev}', 0x280 + nid, 8, 1.0 / cfg.sync_period),
                 (f'heartbeat drive {dev}', 0x700 + nid, 1, 1.0 / cfg.heartbeat_period)]
    rows.append(('heartbeat master', 0x700 + cfg.master_id, 1, 1.0 / cfg.master_heartbeat_period))
    for dev in (FORCE, SLOPE):
        for spec in p.frames_of(dev).values():
            if spec.cycle_time:
                rows.append((spec.name, spec.frame_id, spec.length, 1.0 / spec.cycle_time))
    frames = []
    total = 0.0
    for name, fid, dlc, hz in rows:
        bits = frame_bits(dlc)
        frames.append({'frame': name, 'id': f'0x{fid:03X}', 'dlc': dlc, 'bits': bits, 'rate_hz': hz,
                       'bit_per_s': bits * hz})
        total += bits * hz
    return {'bitrate': rate_bps, 'frames': frames, 'bit_per_s': total, 'load': total / rate_bps,
            'frames_per_s': sum(f['rate_hz'] for f in frames), 'limit': LOAD_LIMIT,
            'within_limit': total / rate_bps <= LOAD_LIMIT}
