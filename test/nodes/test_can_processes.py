"""The CAN graph split over processes: python-can-remote on 127.0.0.1 for the bus, DDS on loopback.

Processes: the python-can-remote server (RemoteServerProcess, a free port on 127.0.0.1); the
mock walker on the remote bus (``bringup --nodes mock_hardware``, interface bus, wall-clock
time); the CAN nodes (``bringup --nodes wheel_drives,force_sensor,slope_sensor``, source can on
the remote bus); and this test process with planner + mpc_controller + a probe in a private
Context. Frames go end to end: the mock's feedback becomes wheel_states that reach the
controller, the controller's torque commands become frames that reach the mock's drives
(its /diagnostics 'command' status turns OK and its watchdog stays clear while the user pushes
the walker forward). Skipped, with the reason, only if the remote server cannot start.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from mock_rig import Probe, ros, spin_until  # type: ignore[import-not-found]

from walkassist_ros.can.bus import RemoteServerProcess, remote_available
from walkassist_ros.can.errors import CanLayerError
from walkassist_ros.control.params import load_config
from walkassist_ros.nodes.mpc_controller import MpcController
from walkassist_ros.nodes.planner import Planner
from walkassist_ros.nodes.spin import parameters_of
from walkassist_ros.sim.walk import SCENARIOS

OK = DiagnosticStatus.OK[0]


@pytest.fixture
def server() -> Iterator[RemoteServerProcess]:
    ok, why = remote_available()
    if not ok:
        pytest.skip(why)
    srv = RemoteServerProcess(channel=f'split-{os.getpid()}')
    try:
        srv.start()
    except CanLayerError as err:
        pytest.skip(f'the python-can-remote server cannot start: {err}')
    try:
        yield srv
    finally:
        srv.stop()


def _bringup(nodes: str, *params: str) -> subprocess.Popen[bytes]:
    args = [sys.executable, '-m', 'walkassist_ros.nodes.bringup', '--nodes', nodes, '--executor', 'single',
            '--ros-args', '--log-level', 'warn']
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ))


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """End the child we started (SIGINT: a clean rclpy shutdown), kill it if it does not go."""
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


def test_split_processes_exchange_frames_end_to_end(server: RemoteServerProcess) -> None:
    assert server.url is not None and server.url.startswith('ws://127.0.0.1:')
    bus = ['bus.interface:=remote', f'bus.channel:={server.url}']
    sc = SCENARIOS['s_shape']
    procs = [
        _bringup('mock_hardware', 'interface:=bus', 'use_sim_clock:=false', 'history:=false', *bus),
        _bringup('wheel_drives,force_sensor,slope_sensor', 'source:=can', *bus),
    ]
    try:
        config = load_config()
        with ros() as (ctx, ex, nodes):
            probe = Probe(ctx)
            controller = MpcController(context=ctx, parameter_overrides=parameters_of(
                config, initial_pose__x=sc.start.x, initial_pose__y=sc.start.y, initial_pose__theta=sc.start.theta))
            planner = Planner(context=ctx, parameter_overrides=parameters_of(
                config, goal__enabled=True, goal__x=sc.goal.x, goal__y=sc.goal.y, goal__theta=sc.goal.theta,
                start__from_odom=False, start__x=sc.start.x, start__y=sc.start.y, start__theta=sc.start.theta))
            nodes += [probe, controller, planner]
            for n in nodes:
                ex.add_node(n)

            def diag_ok(name: str) -> bool:
                s = [(lvl, m) for n, lvl, m in probe.diag if n == name]
                return bool(s) and s[-1][0] == OK

            # wheel states from the mock's feedback frames, through wheel_drives, reach this process
            assert spin_until(ex, lambda: len(probe.wheel) > 50, deadline=40.0), \
                [p.poll() for p in procs]
            assert spin_until(ex, lambda: len(probe.force) > 20 and len(probe.imu) > 20, deadline=10.0)
            # the controller's torque commands, through wheel_drives, reach the mock's drives
            assert spin_until(ex, lambda: diag_ok('mock_hardware: command'), deadline=10.0)
            assert spin_until(ex, lambda: diag_ok('wheel_drives: safe_state'), deadline=10.0)
            assert spin_until(ex, lambda: diag_ok('mpc_controller: wheel_states'), deadline=10.0)
            # the user pushes: the walker rolls forward under the controller's (released) brakes
            assert spin_until(ex, lambda: probe.wheel[-1].velocity[0] > 0.5, deadline=20.0)
            assert abs(probe.force[-1].wrench.force.x - 10.0) < 2.0
            t0 = time.monotonic()
            assert spin_until(ex, lambda: time.monotonic() - t0 > 0.5)
            assert diag_ok('mock_hardware: command')  # commands keep coming: the drive watchdog stays clear
            assert all(p.poll() is None for p in procs)
    finally:
        for p in procs:
            _stop(p)
