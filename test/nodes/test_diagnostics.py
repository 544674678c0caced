"""/diagnostics as diagnostic_updater publishes it: hardware_id on every status, each period besides on change.

Also config/diagnostic_analyzers.yaml: diagnostic_aggregator's layout, and every node's statuses
fall under one of its analyzers.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from walkassist_ros.nodes import topics  # noqa: E402
from walkassist_ros.nodes.bringup import NODES  # noqa: E402
from walkassist_ros.nodes.checks import to_sec, to_time_msg  # noqa: E402
from walkassist_ros.nodes.diagnostics import DIAGNOSTICS_QOS, OK, Diagnostics  # noqa: E402
from walkassist_ros.nodes.planner import Planner  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
ANALYZERS = ROOT / 'config' / 'diagnostic_analyzers.yaml'
#: Parameters that keep a node from touching the machine (files) while it is looked at.
_QUIET = {'mpc_controller': [Parameter('pose_file', value='')],
          'mock_hardware': [Parameter('autostart', value=False)],
          'recorder': []}


@pytest.fixture
def ctx() -> Iterator[rclpy.context.Context]:
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.shutdown(context=context)


def _spin_until(ex: SingleThreadedExecutor, cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        ex.spin_once(timeout_sec=0.02)
    return cond()


@pytest.mark.parametrize('name', list(NODES))
def test_every_node_publishes_its_statuses_with_a_hardware_id_without_any_change(
        ctx: rclpy.context.Context, name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each node, left alone, publishes all its statuses again within a period, each with a hardware_id."""
    monkeypatch.chdir(tmp_path)  # the recorder's bag goes here
    module, cls_name = NODES[name]
    cls = getattr(importlib.import_module(module), cls_name)
    node = cls(context=ctx, parameter_overrides=_QUIET.get(name, []))
    listener = rclpy.create_node('diag_listener', context=ctx)
    got: list[DiagnosticArray] = []
    listener.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, got.append, DIAGNOSTICS_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(listener)
    try:
        # joined after the node's first statuses went out: only the periodic publication reaches it
        ours = lambda: [a for a in got if a.status and a.status[0].name.startswith(f'{name}: ')]  # noqa: E731
        assert _spin_until(ex, lambda: len(ours()) >= 2), f'{name}: statuses not published periodically'
        for array in ours():
            for status in array.status:
                assert status.hardware_id, f'{status.name}: empty hardware_id'
        assert {s.name for s in ours()[-1].status} == {f'{name}: {w}' for w in node_statuses(node)}
    finally:
        ex.shutdown()
        node.destroy_node()
        listener.destroy_node()


def node_statuses(node: object) -> set[str]:
    """The ``what`` of every status a node keeps (its Diagnostics object, whatever its attribute)."""
    for attr in ('diagnostics', '_diag', '_diagnostics'):
        diag = getattr(node, attr, None)
        if isinstance(diag, Diagnostics):
            return {s.name.split(': ', 1)[1] for s in diag.statuses()}
    msg = f'{type(node).__name__} has no Diagnostics'
    raise AssertionError(msg)


def test_the_period_is_on_the_node_clock_and_a_change_still_goes_out_at_once(ctx: rclpy.context.Context) -> None:
    """On simulated time: a quiet planner publishes once per simulated second; a set() publishes at once."""
    planner = Planner(context=ctx, parameter_overrides=[Parameter('use_sim_time', value=True)])
    n = rclpy.create_node('clock_owner', context=ctx)
    clock = n.create_publisher(Clock, topics.CLOCK, 10)
    got: list[DiagnosticArray] = []
    n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, got.append, DIAGNOSTICS_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(planner)
    ex.add_node(n)
    try:
        assert _spin_until(ex, lambda: clock.get_subscription_count() > 0 and
                           n.count_publishers(topics.DIAGNOSTICS) > 0)
        t = 100.0
        for _ in range(60):  # 6 s of simulated time in 0.1 s steps
            t += 0.1
            clock.publish(Clock(clock=to_time_msg(t)))
            assert _spin_until(ex, lambda s=t: abs(planner.get_clock().now().nanoseconds * 1e-9 - s) < 1e-6)
            for _ in range(3):
                ex.spin_once(timeout_sec=0.01)
        stamps = [to_sec(a.header.stamp) for a in got if to_sec(a.header.stamp) > 100.0]
        assert stamps[0] == pytest.approx(100.1)  # the timer was overdue when the clock jumped from 0 to 100.1 s
        stamps = stamps[1:]
        assert len(stamps) in (5, 6), stamps
        gaps = [b - a for a, b in zip(stamps, stamps[1:])]
        assert all(0.95 <= g <= 1.15 for g in gaps), gaps  # simulated seconds: one per period
        before = len(got)
        planner.diagnostics.set('route', OK, 'a change')
        assert _spin_until(ex, lambda: len(got) > before)
        assert to_sec(got[-1].header.stamp) == pytest.approx(t)
    finally:
        ex.shutdown()
        planner.destroy_node()
        n.destroy_node()


def test_a_bad_period_is_refused(ctx: rclpy.context.Context) -> None:
    """Diagnostics(period=0) raises naming the period."""
    node = rclpy.create_node('diag_period', context=ctx)
    try:
        with pytest.raises(ValueError, match='period'):
            Diagnostics(node, period=0.0)
        assert Diagnostics(node, 'hw').hardware_id == 'hw' and Diagnostics(node).hardware_id == 'diag_period'
    finally:
        node.destroy_node()


def _analyzers() -> dict:
    return yaml.safe_load(ANALYZERS.read_text(encoding='utf-8'))['analyzers']['ros__parameters']


def _matches(analyzer: dict, name: str) -> bool:
    """The matching of ``GenericAnalyzer`` (diagnostic_aggregator): startswith, contains, name, expected, regex."""
    import re
    rules = {k: analyzer.get(k, []) for k in ('startswith', 'contains', 'name', 'expected', 'regex',
                                              'find_and_remove_prefix')}
    rules = {k: [v] if isinstance(v, str) else list(v) for k, v in rules.items()}
    return (any(name.startswith(p) for p in rules['startswith'] + rules['find_and_remove_prefix'])
            or any(c in name for c in rules['contains']) or name in rules['name'] + rules['expected']
            or any(re.match(r, name) for r in rules['regex']))


def test_the_analyzers_cover_every_node() -> None:
    """diagnostic_analyzers.yaml: GenericAnalyzers under one path; each node's '<node>: x' falls under one."""
    params = _analyzers()
    assert isinstance(params.get('path'), str) and params['path']
    analyzers = {k: v for k, v in params.items() if isinstance(v, dict)}
    assert analyzers
    for key, analyzer in analyzers.items():
        assert analyzer['type'] == 'diagnostic_aggregator/GenericAnalyzer', key
        assert isinstance(analyzer['path'], str) and analyzer['path'], key
        assert float(analyzer.get('timeout', 5.0)) > 1.0  # beyond the 1 s period: a quiet node is not stale
    for name in NODES:
        matched = [k for k, a in analyzers.items() if _matches(a, f'{name}: anything')]
        assert len(matched) == 1, f'{name}: analyzers {matched}'


def test_an_unchanged_status_is_reused_and_a_changed_one_built_anew(ctx: rclpy.context.Context) -> None:
    """publish() reuses the message of a status whose level, message and values (types too) stand."""
    from rclpy.node import Node

    from walkassist_ros.nodes.diagnostics import WARN, make_status

    node = Node('diag_cache_probe', context=ctx)
    try:
        diag = Diagnostics(node, period=None)
        sent: list[DiagnosticArray] = []
        diag._pub.publish = sent.append  # type: ignore[method-assign]  # noqa: SLF001
        diag.set('a', OK, 'fine', {'n': 1, 'x': 0.5})
        diag.set('b', OK, 'fine', {'flag': True})
        diag.publish()
        diag.publish()
        first, second = sent[-2].status, sent[-1].status
        assert [s is t for s, t in zip(first, second)] == [True, True]
        for change in [('a', OK, 'fine', {'n': 2, 'x': 0.5}), ('a', WARN, 'fine', {'n': 2, 'x': 0.5}),
                       ('a', WARN, 'other', {'n': 2, 'x': 0.5}), ('b', OK, 'fine', {'flag': 1})]:
            before = sent[-1].status
            diag.set(*change)  # (a change of level goes out at once)
            diag.publish()
            now = {s.name: s for s in sent[-1].status}
            expected = make_status(diag.name(change[0]), change[1], change[2], change[3], diag.hardware_id)
            assert now[expected.name] == expected  # the new state, values as printed ('1', not 'True')
            assert [s is t for s, t in zip(before, sent[-1].status)].count(False) == 1
    finally:
        node.destroy_node()
