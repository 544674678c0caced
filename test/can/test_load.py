"""Tests of the bus-load computation and of the CAN benchmark's output (no timing assertions)."""

from __future__ import annotations

import json

import pytest

from walkassist_ros.bench.can import bench_can
from walkassist_ros.can.load import (
    LOAD_LIMIT,
    bus_load,
    frame_bits,
    load_table,
)
from walkassist_ros.can.protocol import Protocol


@pytest.mark.parametrize(('dlc', 'extended', 'bits'), [(0, False, 55), (4, False, 95), (8, False, 135),
                                                       (8, True, 160), (0, True, 80)])
def test_frame_bits_worst_case_stuffing(dlc: int, extended: bool, bits: int) -> None:
    """Worst-case stuffed frame lengths: 135 bits for 8 standard bytes, 160 extended (Tindell and Burns)."""
    assert frame_bits(dlc, extended) == bits


def test_frame_bits_without_stuffing() -> None:
    """Without stuffing a standard frame is 47 + 8 n bits."""
    assert frame_bits(8, stuffing=False) == 111


def test_frame_bits_refuses_fd_lengths() -> None:
    """Classical CAN carries at most 8 bytes."""
    with pytest.raises(ValueError, match='0 to 8 bytes'):
        frame_bits(12)


def test_bus_load_within_budget(protocol: Protocol) -> None:
    """At the DBC's frame rates the load is at most 30 % of 500 kbit/s (70 700 bit/s, 14.1 %)."""
    load = bus_load(protocol)
    assert load['bitrate'] == 500000
    assert load['bit_per_s'] == pytest.approx(100 * (95 * 3 + 135 * 3) + 10 * 85 * 2)
    assert load['load'] <= LOAD_LIMIT and load['within_limit']
    assert '| **total** |' in load_table(load)


def test_bench_can_is_json_able(protocol: Protocol) -> None:
    """bench_can() returns JSON-able numbers for every frame (small run; no timing assertions)."""
    out = bench_can(repeat=20, latency_samples=5, protocol=protocol)
    text = json.dumps(out)
    back = json.loads(text)
    assert set(back['per_frame']) == {s.name for s in protocol.frames}
    assert back['bus_load']['within_limit'] is True
    assert back['feedback_to_torque']['samples'] == 5
    assert back['encode_us']['median_us'] > 0 and back['decode_us']['median_us'] > 0


def test_cia402_bus_load_at_the_default_rates() -> None:
    """The CiA 402 load at the defaults: SYNC, 3 PDOs a drive at 100 Hz, heartbeats at 20 Hz, the sensors: 19.9 %."""
    from walkassist_ros.can.load import cia402_bus_load

    load = cia402_bus_load()
    assert load['bit_per_s'] == pytest.approx(100 * 55 + 2 * 100 * (95 + 105 + 135) + 3 * 20 * 65 + 100 * (95 + 135))
    assert load['load'] == pytest.approx(0.1988)
    assert load['within_limit']
    assert {f['frame'] for f in load['frames']} >= {'SYNC', 'RPDO1 drive R', 'TPDO2 drive L', 'heartbeat master',
                                                    'HandleForce', 'SlopeSensor'}


def test_cia402_load_follows_the_sync_period() -> None:
    """Halving the SYNC period doubles the PDO share (the budget check is the caller's to read)."""
    from walkassist_ros.can.cia402_config import Cia402Config
    from walkassist_ros.can.load import cia402_bus_load

    slow, fast = cia402_bus_load(Cia402Config()), cia402_bus_load(Cia402Config(sync_period=0.005))
    pdo = 100 * 55 + 2 * 100 * (95 + 105 + 135)
    assert fast['bit_per_s'] - slow['bit_per_s'] == pytest.approx(pdo)


def test_bench_cia402_is_json_able() -> None:
    """bench_cia402() brings the emulated drives up and returns JSON-able numbers (no timing assertions)."""
    from walkassist_ros.bench.can import bench_cia402

    back = json.loads(json.dumps(bench_cia402(seconds=0.3)))
    assert back['bus_load']['within_limit'] is True
    assert back['bring_up_s'] > 0
    assert back['sync_to_tpdos_ms']['samples'] > 0
