"""The mock's topic side: reused messages equal to freshly built ones, commands taken as CDR and decoded."""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import rclpy
from mock_rig import mock, ros  # type: ignore[import-not-found]
from rclpy.node import Node
from rclpy.serialization import serialize_message

from walkassist_ros.nodes.checks import time_parts, to_time_msg
from walkassist_ros.nodes.diagnostics import OK, WARN
from walkassist_ros.nodes.force_sensor import wrench_message
from walkassist_ros.nodes.mock_topics import MockTopics
from walkassist_ros.nodes.slope_sensor import imu_message
from walkassist_ros.nodes.wheel_messages import joint_state_message, torque_command
from walkassist_ros.sim.devices import ForceSample, ImuSample, Sample, WheelSample


@contextmanager
def _topics(accel_variance: float, gyro_variance: float) -> Iterator[tuple[MockTopics, list[Any]]]:
    """The mock's topics on a node of a private context, the publishers replaced by a list of message copies."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = Node('mock_topics_test', context=ctx)
    try:
        out = MockTopics(node, accel_variance, gyro_variance)
        sent: list[Any] = []
        for pub in (out.force_pub, out.imu_pub, out.wheel_pub):
            pub.publish = lambda msg: sent.append(copy.deepcopy(msg))  # type: ignore[method-assign]
        yield out, sent
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _built(sample: Sample, default: float, accel_variance: float, gyro_variance: float) -> Any:
    """The message the builder functions make of ``sample`` (stamped with its stamp, else ``default`` [s])."""
    stamp = to_time_msg(default if sample.stamp is None else sample.stamp)
    if isinstance(sample, ForceSample):
        return wrench_message(sample.force, stamp)
    if isinstance(sample, ImuSample):
        return imu_message(sample.accel, sample.gyro, stamp, accel_variance=accel_variance,
                           gyro_variance=gyro_variance)
    return joint_state_message(sample, stamp)


def test_the_reused_messages_equal_freshly_built_ones() -> None:
    nan = math.nan
    ticks: list[tuple[float, list[Sample]]] = [
        (1.0, [ForceSample(None, 10.0), ImuSample(None, (0.1, 0.0, 9.81), (0.0, 0.0, 0.2)),
               WheelSample(None, (0.5, 0.4), (1.0, 0.9), (0.3, -0.2))]),
        # the gyro missing, then back; stamps of their own (a delay line); numpy floats
        (1.005, [ImuSample(1.0, (np.float64(0.2), 0.1, 9.8), None), ForceSample(0.995, np.float64(-3.5)),
                 WheelSample(1.005, (np.float64(0.6), 0.5), (1.1, 1.0), (0.0, 0.0))]),
        (1.01, [ImuSample(None, (0.3, 0.2, 9.7), (0.01, 0.02, 0.3)), ImuSample(None, (nan, nan, nan), (nan,) * 3)]),
        (2.5e3, [WheelSample(None, (nan, nan), (nan, nan), (nan, nan)), ForceSample(None, nan),
                 ImuSample(None, (nan, nan, nan), None), ImuSample(None, (0.0, 0.0, 9.81), None)]),
    ]
    with _topics(2.5e-5, 4e-6) as (out, sent):
        for t, samples in ticks:
            sent.clear()
            awaited = out.publish([('topic', s) for s in samples], time_parts(t))
            assert len(sent) == len(samples)
            for sample, msg in zip(samples, sent):
                want = _built(sample, t, 2.5e-5, 4e-6)
                # NaN != NaN: compare the byte images of the float fields via repr
                assert type(msg) is type(want) and repr(msg) == repr(want), (sample, msg, want)
            wheels = [s for s in samples if isinstance(s, WheelSample)]
            stamp = wheels[-1].stamp if wheels and wheels[-1].stamp is not None else t
            assert awaited == (time_parts(stamp) if wheels else None)


def test_time_parts_are_the_stamp_of_to_time_msg() -> None:
    for t in (0.0, 1.0, 1.005, 31.8276, 2.0**31 - 1.5, 1e-10):
        m = to_time_msg(t)
        assert time_parts(t) == (m.sec, m.nanosec)


def test_a_command_as_cdr_is_applied_and_undecodable_data_refused() -> None:
    with ros() as (ctx, _ex, nodes):
        m = mock(ctx, lock_step=False)
        nodes.append(m)
        m._on_command_data(serialize_message(torque_command(m.sim_time, 0.5, -0.25, hold=True)))  # noqa: SLF001
        assert m.counts['commands'] == 1 and m.counts['refused_commands'] == 0
        assert m.walker._cmd == (0.5, -0.25) and m.walker._cmd_hold  # noqa: SLF001
        assert m._diag.level('command') == OK  # noqa: SLF001
        m._on_command_data(b'\x00\x01\x00\x00\x07')  # noqa: SLF001 - CDR header, then a truncated JointState
        assert m.counts['commands'] == 1 and m.counts['refused_commands'] == 1
        assert m._diag.level('command') == WARN and 'corrupt' in (m._diag.message('command') or '')  # noqa: SLF001
