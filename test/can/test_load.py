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
