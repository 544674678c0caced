"""The fault model both drive backends share: conditions, the receive guard, the send-failure back-off."""

from __future__ import annotations

import queue
from types import SimpleNamespace
from typing import Any

import pytest

from walkassist_ros.can.faults import BUS, Fault, FaultTracker, Level


class _Tracker(FaultTracker):
    """A tracker on a clock set by hand, its reports kept."""

    def __init__(self) -> None:
        self.config = SimpleNamespace(backoff_initial=0.1, backoff_factor=2.0, backoff_max=5.0, report_interval=1.0)
        self.reports: list[Fault] = []
        self.updates: list[tuple[Any, ...]] = []
        self.on_fault = self.reports.append
        self.on_update = lambda *u: self.updates.append(u)
        self.now = 10.0
        self.clock = lambda: self.now
        self.faults = queue.Queue(10)
        self.stats = {'faults_dropped': 0, 'tx_failed': 0}
        self._init_tracker()


def test_a_condition_begins_repeats_and_clears_after_its_backoff() -> None:
    """Reported at its start, again once per report interval with the count, cleared after the back-off of health."""
    t = _Tracker()
    with t._lock:
        t._occur(10.0, 'drive_left', 'timeout', Level.ERROR, 'silent')
        t._occur(10.5, 'drive_left', 'timeout', Level.ERROR, 'silent')
        t._occur(11.0, 'drive_left', 'timeout', Level.ERROR, 'silent')
        t._evidence(11.0, lambda c: c.kind == 'timeout')
        t._settle(11.05)
        assert not t.healthy()
        t._settle(11.2)
    t._flush()
    assert [(f.active, f.count) for f in t.reports] == [(True, 1), (True, 2), (False, 0)]
    assert t.healthy() and t.drain_faults() == t.reports


def test_a_failing_receive_handler_is_a_condition_and_a_failing_callback_is_swallowed() -> None:
    """The guard turns a raising handler into an ERROR ``internal`` naming the id; on_update raising is logged."""
    t = _Tracker()

    def boom(data: bytes, now: float) -> None:
        raise ValueError(f'cannot read {data!r}')

    t._receive_guarded(boom, b'\x01', can_id=0x181)
    (f,) = t.active_faults()
    assert (f.source, f.kind, f.level) == (BUS, 'internal', Level.ERROR)
    assert 'receive path failed on 0x181: ValueError' in f.message
    t._receive_guarded(lambda data, now: ('drive_right', (data, now)), b'\x02')
    assert t.updates == [('drive_right', (b'\x02', 10.0))]

    def bad_update(*u: object) -> None:
        raise RuntimeError('subscriber gone')

    t.on_update = bad_update
    t._receive_guarded(lambda data, now: ('drive_right', data), b'\x03')  # does not raise


@pytest.mark.parametrize('failures', [1, 3])
def test_send_failures_grow_the_backoff(failures: int) -> None:
    """Each failed send while the condition lasts doubles its back-off; no send before it has passed."""
    t = _Tracker()
    with t._lock:
        for _ in range(failures):
            t._send_failed(10.0, 'send of DriveR failed: CanOperationError')
    backoff = 0.1 * 2.0 ** (failures - 1)
    assert t._retry_at == pytest.approx(10.0 + backoff)
    assert t.stats['tx_failed'] == failures
    (f,) = t.active_faults()
    assert (f.kind, f.level) == ('send_failed', Level.ERROR)
