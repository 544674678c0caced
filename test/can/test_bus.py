"""Tests of bus opening from parameters, and of the python-can-remote bridge across processes on 127.0.0.1."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from can_rig import wait_for

from walkassist_ros.can.bus import (
    BusParams,
    RemoteServerProcess,
    RemoteServerThread,
    open_bus,
    remote_available,
)
from walkassist_ros.can.driver import WalkerBus
from walkassist_ros.can.driver_config import DriverConfig
from walkassist_ros.can.errors import CanLayerInitializationError
from walkassist_ros.can.protocol import Protocol

ROOT = Path(__file__).resolve().parents[2]


def test_virtual_bus_from_parameters(channel: str) -> None:
    """Two virtual buses opened from parameters on one channel see each other's frames."""
    params = BusParams.from_mapping({'interface': 'virtual', 'channel': channel, 'bitrate': 500000})
    a, b = params.open(), open_bus('virtual', channel)
    try:
        a.send(can.Message(arbitration_id=0x120, data=b'\x01\x02', is_extended_id=False))
        msg = b.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x120 and bytes(msg.data) == b'\x01\x02'
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize(('params', 'pattern'), [
    ({'interface': 'pcan'}, "CAN interface must be one of \\('socketcan', 'virtual', 'remote'\\)"),
    ({'interface': 'virtual', 'bitrate': 5}, 'bitrate must be an integer in'),
    ({'interface': 'virtual', 'channel': ''}, 'channel must be a non-empty string'),
    ({'interface': 'remote', 'channel': 'ws://192.0.2.1:54701/'}, 'must stay on loopback'),
    ({'interface': 'remote', 'channel': 'http://127.0.0.1:1/'}, 'must be ws://127.0.0.1:PORT/'),
    ({'interfaces': 'virtual'}, "unknown CAN bus parameters \\['interfaces'\\]"),
])
def test_bad_bus_parameters(params: dict, pattern: str) -> None:
    """Bad bus parameters are refused with the reason."""
    with pytest.raises(CanLayerInitializationError, match=pattern):
        BusParams.from_mapping(params)


def test_socketcan_failure_is_an_initialization_error() -> None:
    """A SocketCAN channel that does not exist (or a kernel without SocketCAN) gives the reason and a hint."""
    expected = r'cannot open CAN bus socketcan:walkertest9.*virtual or remote'
    with pytest.raises(CanLayerInitializationError, match=expected):
        open_bus('socketcan', 'walkertest9')


def test_remote_server_refuses_other_hosts() -> None:
    """The server helpers bind loopback only."""
    with pytest.raises(CanLayerInitializationError, match='binds loopback only'):
        RemoteServerProcess(host='0.0.0.0')
    with pytest.raises(CanLayerInitializationError, match='binds loopback only'):
        RemoteServerThread(host='0.0.0.0')


def test_remote_without_server() -> None:
    """Connecting to a port where no server listens is an initialization error."""
    from walkassist_ros.can.bus import free_port
    with pytest.raises(CanLayerInitializationError, match='is the python-can-remote server running'):
        open_bus('remote', f'ws://127.0.0.1:{free_port()}/')


@pytest.fixture
def remote_server(channel: str) -> Iterator[RemoteServerProcess]:
    """A python-can-remote server on 127.0.0.1 (a free port) in a child process, or a skip with the reason."""
    ok, why = remote_available()
    if not ok:
        pytest.skip(why)
    srv = RemoteServerProcess('127.0.0.1', 0, 'virtual', channel)
    try:
        srv.start(timeout=10.0)
    except CanLayerInitializationError as exc:
        pytest.skip(f'python-can-remote cannot start here: {exc}')
    assert srv.url is not None and srv.url.startswith('ws://127.0.0.1:')
    yield srv
    srv.stop()


#: The mock walker's bus side in a process of its own: answers at DBC rates, counts the commands it got.
EMULATOR_CHILD = textwrap.dedent("""
    import json, sys, time
    from walkassist_ros.can.bus import open_bus
    from walkassist_ros.can.emulator import WalkerEmulator
    commands = []
    bus = open_bus('remote', sys.argv[1])
    emu = WalkerEmulator(bus, wheels=lambda: ((1.0, 0.5), (1.0, 0.5)), force=lambda: 12.0,
                         specific_force=lambda: (0.0, 0.3, 9.8), on_command=commands.append)
    emu.start(0.001)
    print('ready', flush=True)
    sys.stdin.readline()
    emu.stop()
    print(json.dumps({'commands': len(commands), 'torques': sorted({round(c.torque, 3) for c in commands}),
                      'tx': emu.stats['tx']}), flush=True)
    bus.shutdown()
""")


def test_across_processes_through_python_can_remote(remote_server: RemoteServerProcess) -> None:
    """Driver here, emulator in a second process, python-can-remote server in a third, all on 127.0.0.1."""
    assert remote_server.url is not None
    child = subprocess.Popen([sys.executable, '-c', EMULATOR_CHILD, remote_server.url], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True, cwd=ROOT)
    bus = None
    drv = None
    try:
        assert child.stdout is not None and child.stdin is not None
        assert child.stdout.readline().strip() == 'ready'
        bus = open_bus('remote', remote_server.url)
        drv = WalkerBus(bus, Protocol.load(), DriverConfig(timeout_cycles=20.0))
        assert wait_for(lambda: drv.wheels().valid and drv.force().valid and drv.slope().valid, timeout=5.0), \
            drv.active_faults()
        w, f, s = drv.wheels(), drv.force(), drv.slope()
        assert w.right.velocity == pytest.approx(0.5, abs=1e-3) and f.force == pytest.approx(12.0)
        assert s.ay == pytest.approx(0.3, abs=1e-3)
        for _ in range(20):
            assert drv.send_torque(0.75, 0.75)
            time.sleep(0.01)
        assert wait_for(lambda: drv.wheel('drive_right').status.get('WatchdogTripped') == 0, timeout=2.0)
        child.stdin.write('stop\n')
        child.stdin.flush()
        out = json.loads(child.stdout.readline())
        assert out['commands'] == 40 and out['torques'] == [0.75] and out['tx'] > 20
    finally:
        if drv is not None:
            drv.stop()
        if bus is not None:
            bus.shutdown()
        if child.poll() is None:
            child.kill()
        child.wait(5.0)
        if child.stdout is not None:
            child.stdout.close()
        if child.stdin is not None:
            child.stdin.close()


def test_remote_server_thread_in_process(channel: str) -> None:
    """The in-process server helper serves two clients on 127.0.0.1."""
    ok, why = remote_available()
    if not ok:
        pytest.skip(why)
    with RemoteServerThread(channel=channel) as srv:
        a, b = open_bus('remote', srv.url), open_bus('remote', srv.url)
        try:
            a.send(can.Message(arbitration_id=0x130, data=bytes(8), is_extended_id=False))
            msg = b.recv(2.0)
            assert msg is not None and msg.arbitration_id == 0x130
        finally:
            a.shutdown()
            b.shutdown()
