"""Bus load at the DBC's frame rates, and the cost of encoding and decoding a frame.

Frame length (classical CAN, worst-case bit stuffing, Tindell and Burns):

* standard 11-bit id, n data bytes: ``47 + 8 n + floor((34 + 8 n - 1) / 4)`` bits
  (47 bits of SOF, id, control, CRC, delimiters, ACK, EOF and inter-frame
  space; 34 + 8 n of them are exposed to stuffing, one stuff bit per 4 after
  the first);
* extended 29-bit id: ``67 + 8 n + floor((54 + 8 n - 1) / 4)`` bits.

The load is the sum over frames of bits x rate (rate = 1 / GenMsgCycleTime),
as a share of the bitrate (:func:`cia402_bus_load`: with CiA 402 drives in place of the
DBC ones). :func:`bench_can` and :func:`bench_cia402` return JSON-able numbers; the
lead wires it into ``walkassist bench``; ``python -m walkassist_ros.can bench``
prints them, ``python -m walkassist_ros.can load`` the load table.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from typing import Any

import can

from walkassist_ros.can.protocol import (
    DRIVE_LEFT,
    DRIVE_RIGHT,
    CounterCheck,
    FrameSpec,
    Protocol,
)

__all__ = ['LOAD_LIMIT', 'bench_can', 'bench_cia402', 'bus_load', 'cia402_bus_load', 'frame_bits', 'load_table']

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


def _sample_values(p: Protocol, spec: FrameSpec) -> dict[str, float]:
    """Mid-range values for every signal except counter and checksum."""
    out = {}
    for s in spec.signals:
        if s in (spec.counter, spec.checksum):
            continue
        lo, hi = spec.ranges.get(s, (0.0, 0.0))
        sig = spec.message.get_signal_by_name(s)
        v = lo + 0.37 * (hi - lo)
        out[s] = round(v) if sig.scale == 1 and not sig.is_float else v
    return out


def _stats_us(samples: list[float]) -> dict[str, float]:
    xs = sorted(samples)
    return {'median_us': statistics.median(xs) * 1e6, 'p99_us': xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1e6,
            'mean_us': statistics.fmean(xs) * 1e6}


def _latency(p: Protocol, n: int) -> dict[str, Any]:
    """Feedback frame sent -> driver update callback -> torque command -> the drive receives it (virtual bus)."""
    import threading

    from walkassist_ros.can.driver import DriverConfig, WalkerBus
    from walkassist_ros.can.emulator import WalkerEmulator

    channel = f'bench-{time.monotonic_ns()}'
    a = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    b = can.Bus(interface='virtual', channel=channel, ignore_config=True)
    got = threading.Event()
    sent_at: list[float] = [0.0]
    lat: list[float] = []

    def on_update(device: str, reading: Any) -> None:
        if device == DRIVE_RIGHT:
            drv.send_torque(-0.1 * reading.velocity, 0.0)

    def on_command(cmd: Any) -> None:
        if cmd.device == DRIVE_RIGHT:
            lat.append(time.perf_counter() - sent_at[0])
            got.set()

    emu = WalkerEmulator(b, p, wheels=lambda: ((0.0, 1.0), (0.0, 1.0)), force=lambda: 0.0,
                         specific_force=lambda: (0.0, 0.0, 9.81), on_command=on_command,
                         devices=(DRIVE_RIGHT, DRIVE_LEFT))
    drv = WalkerBus(a, p, DriverConfig(monitor_period=None, devices=(DRIVE_RIGHT, DRIVE_LEFT)),
                    on_update=on_update)
    fb = next(tx for tx in emu._tx if tx.device == DRIVE_RIGHT and tx.role == 'feedback')
    try:
        for _ in range(n):
            got.clear()
            msg = emu._frame(fb, time.monotonic(), ((0.0, 1.0), (0.0, 1.0)))
            sent_at[0] = time.perf_counter()
            b.send(msg)
            got.wait(0.5)
    finally:
        drv.stop()
        emu.stop()
        a.shutdown()
        b.shutdown()
    out: dict[str, Any] = {'samples': len(lat), 'lost': n - len(lat)}
    if lat:
        xs = sorted(lat)
        out.update({'median_ms': statistics.median(xs) * 1e3, 'p99_ms': xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1e3,
                    'max_ms': xs[-1] * 1e3})
    return out


def bench_can(repeat: int = 2000, latency_samples: int = 300, protocol: Protocol | None = None) -> dict[str, Any]:
    """Bus load, encode/decode cost per frame (counter and checksum included) and the feedback-to-torque latency.

    JSON-able. ``repeat`` encodes and decodes per frame; ``latency_samples``
    round trips (0: skip) on a virtual bus in this process.
    """
    p = protocol or Protocol.load()
    per_frame = {}
    enc_all: list[float] = []
    dec_all: list[float] = []
    for spec in p.frames:
        values = _sample_values(p, spec)
        enc: list[float] = []
        dec: list[float] = []
        check = CounterCheck()
        for i in range(repeat):
            t0 = time.perf_counter()
            msg = p.encode(spec, values, i)
            t1 = time.perf_counter()
            check.check(p.decode(msg))
            t2 = time.perf_counter()
            enc.append(t1 - t0)
            dec.append(t2 - t1)
        enc_all += enc
        dec_all += dec
        per_frame[spec.name] = {'encode': _stats_us(enc), 'decode': _stats_us(dec)}
    load = bus_load(p)
    out: dict[str, Any] = {
        'bus_load': {'bitrate': load['bitrate'], 'bit_per_s': load['bit_per_s'], 'load': load['load'],
                     'limit': load['limit'], 'within_limit': load['within_limit']},
        'encode_us': _stats_us(enc_all), 'decode_us': _stats_us(dec_all),
        'per_frame': per_frame, 'repeat': repeat,
        'python': sys.version.split()[0],
    }
    if latency_samples > 0:
        out['feedback_to_torque'] = _latency(p, latency_samples)
    for v in out['encode_us'].values():
        assert math.isfinite(v)
    return out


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
    from walkassist_ros.can.cia402 import Cia402Config
    from walkassist_ros.can.protocol import FORCE, SLOPE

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


def bench_cia402(seconds: float = 3.0) -> dict[str, Any]:
    """The CiA 402 bus load at the default rates, and the master against the emulated drives on a virtual bus.

    Measured on the wall clock in this process (a sniffing bus stamps every frame): the
    bring-up time (master start to both drives in Operation Enabled), the SYNC period and
    the time from a SYNC to both drives' TPDO pairs, over ``seconds`` of running with a
    torque command every SYNC; frames per second seen.
    """
    import threading

    from walkassist_ros.can.cia402 import Cia402Master
    from walkassist_ros.can.cia402_emulator import Cia402Emulator

    load = cia402_bus_load()
    channel = f'bench402-{time.monotonic_ns()}'
    buses = [can.Bus(interface='virtual', channel=channel, ignore_config=True) for _ in range(3)]
    emu = Cia402Emulator(buses[1], wheels=lambda: ((0.0, 1.0), (0.0, 1.0))).start(0.002)
    seen: list[tuple[float, int]] = []
    stop = threading.Event()

    def sniff() -> None:
        while not stop.is_set():
            msg = buses[2].recv(0.05)
            if msg is not None:
                seen.append((msg.timestamp, msg.arbitration_id))

    sniffer = threading.Thread(target=sniff, daemon=True)
    sniffer.start()
    t0 = time.monotonic()
    master = Cia402Master(buses[0])
    bring_up = math.nan
    try:
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not master.operation_enabled():
            master.send_torque(0.1, 0.1)
            time.sleep(0.01)
        if master.operation_enabled():
            bring_up = time.monotonic() - t0
        seen.clear()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            master.send_torque(0.1, 0.1)
            time.sleep(0.01)
    finally:
        master.stop()
        emu.stop()
        stop.set()
        sniffer.join(1.0)
        for b in buses:
            b.shutdown()
    syncs = [t for t, i in seen if i == 0x080]
    tpdo_ids = {0x181, 0x182, 0x281, 0x282}
    lat = []
    for t_sync, t_next in zip(syncs, [*syncs[1:], math.inf]):
        got = [t for t, i in seen if i in tpdo_ids and t_sync <= t < t_next]
        if len(got) == len(tpdo_ids):
            lat.append(max(got) - t_sync)
    periods = [b - a for a, b in zip(syncs, syncs[1:])]
    out: dict[str, Any] = {
        'bus_load': {k: load[k] for k in ('bitrate', 'bit_per_s', 'load', 'frames_per_s', 'limit', 'within_limit')},
        'frames': load['frames'], 'bring_up_s': bring_up, 'seconds': seconds,
        'frames_per_s_seen': len(seen) / seconds if seconds > 0 else math.nan}
    if periods:
        out['sync_period_ms'] = {'median': statistics.median(periods) * 1e3,
                                 'p99': sorted(periods)[min(len(periods) - 1, int(0.99 * len(periods)))] * 1e3}
    if lat:
        out['sync_to_tpdos_ms'] = {'median': statistics.median(lat) * 1e3,
                                   'p99': sorted(lat)[min(len(lat) - 1, int(0.99 * len(lat)))] * 1e3,
                                   'samples': len(lat)}
    return out
