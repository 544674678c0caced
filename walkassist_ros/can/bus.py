"""Opening the walker's bus from parameters, and serving one to other processes on 127.0.0.1.

=========  ============================  =====================================================
interface  channel                       use
=========  ============================  =====================================================
socketcan  ``can0``                      the robot PC; the bitrate is the kernel's
                                         (``ip link set can0 up type can bitrate 500000``),
                                         python-can cannot set it
virtual    any name, e.g. ``walker``     every node in one process (python-can's virtual bus, as
                                         :class:`~walkassist_ros.can.inprocess.InProcessBus`)
remote     ``ws://127.0.0.1:PORT/``      nodes in several processes: python-can-remote's
                                         websocket bridge, served by :class:`RemoteServerProcess`
=========  ============================  =====================================================

The remote server and its clients stay on loopback: :func:`open_bus` and
:func:`serve` refuse any other host.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import select
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self
from urllib.parse import urlparse

import can

from walkassist_ros.can.errors import CanLayerInitializationError
from walkassist_ros.can.inprocess import InProcessBus

__all__ = [
    'LOOPBACK_HOSTS',
    'BusParams',
    'RemoteServerProcess',
    'RemoteServerThread',
    'free_port',
    'open_bus',
    'remote_available',
    'serve',
]

#: Host names the remote bridge may use.
LOOPBACK_HOSTS = frozenset({'127.0.0.1', 'localhost', '::1'})

_INTERFACES = ('socketcan', 'virtual', 'remote')


@dataclass(frozen=True)
class BusParams:
    """The bus parameters of a node: interface, channel, bitrate [bit/s]."""

    interface: str = 'socketcan'
    channel: str = 'can0'
    bitrate: int = 500000
    receive_own_messages: bool = False

    def __post_init__(self) -> None:
        """Validate."""
        if self.interface not in _INTERFACES:
            msg = f'CAN interface must be one of {_INTERFACES}, got {self.interface!r}'
            raise CanLayerInitializationError(msg)
        if not isinstance(self.channel, str) or not self.channel:
            msg = f'CAN channel must be a non-empty string, got {self.channel!r}'
            raise CanLayerInitializationError(msg)
        if not (isinstance(self.bitrate, int) and 10_000 <= self.bitrate <= 1_000_000):
            msg = f'CAN bitrate must be an integer in [10000, 1000000] bit/s, got {self.bitrate!r}'
            raise CanLayerInitializationError(msg)
        if self.interface == 'remote':
            _check_loopback_url(self.channel)

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any] | None) -> BusParams:
        """From node parameters ``{'interface': ..., 'channel': ..., 'bitrate': ...}``."""
        m = dict(m or {})
        names = {f.name for f in dataclasses.fields(cls)}
        bad = set(m) - names
        if bad:
            msg = f'unknown CAN bus parameters {sorted(bad)} (known: {sorted(names)})'
            raise CanLayerInitializationError(msg)
        return cls(**m)

    def open(self) -> can.BusABC:
        """Open the bus."""
        return open_bus(self.interface, self.channel, self.bitrate, receive_own_messages=self.receive_own_messages)


def _is_loopback(host: str) -> bool:
    if host in LOOPBACK_HOSTS:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_loopback_url(channel: str) -> str:
    url = channel if '://' in channel else 'ws://' + channel
    parsed = urlparse(url)
    if parsed.scheme not in ('ws', 'wss') or not parsed.hostname:
        msg = f'remote CAN channel must be ws://127.0.0.1:PORT/, got {channel!r}'
        raise CanLayerInitializationError(msg)
    if not _is_loopback(parsed.hostname):
        msg = f'remote CAN channel must stay on loopback (127.0.0.1), got host {parsed.hostname!r}'
        raise CanLayerInitializationError(msg)
    return url


def open_bus(interface: str = 'socketcan', channel: str = 'can0', bitrate: int = 500000,
             *, receive_own_messages: bool = False) -> can.BusABC:
    """A python-can bus (configuration files and CAN_* variables are ignored: the parameters decide).

    Raises :class:`CanLayerInitializationError` with the reason when the bus
    cannot be opened (no SocketCAN on this kernel, no remote server, ...).
    """
    params = BusParams(interface, channel, bitrate, receive_own_messages)
    kw: dict[str, Any] = {'interface': interface, 'ignore_config': True,
                          'receive_own_messages': receive_own_messages}
    if interface == 'socketcan':
        kw['channel'] = channel
    elif interface == 'virtual':
        kw['channel'] = channel
        kw['bitrate'] = bitrate
    else:
        kw['channel'] = _check_loopback_url(params.channel)
        kw['bitrate'] = bitrate
    try:
        if interface == 'virtual':
            return InProcessBus(channel, receive_own_messages=receive_own_messages, bitrate=bitrate)
        return can.Bus(**kw)
    except Exception as exc:
        hint = ''
        if interface == 'socketcan':
            hint = (f' (is {channel} up? `ip link set {channel} up type can bitrate {bitrate}`; '
                    'without SocketCAN use interface virtual or remote)')
        elif interface == 'remote':
            hint = ' (is the python-can-remote server running? see RemoteServerProcess)'
        msg = f'cannot open CAN bus {interface}:{channel}: {type(exc).__name__}: {exc}{hint}'
        raise CanLayerInitializationError(msg) from exc


def remote_available() -> tuple[bool, str]:
    """(True, '') if python-can-remote can be imported, else (False, why)."""
    try:
        import can_remote  # noqa: F401
    except Exception as exc:  # noqa: BLE001
        return False, f'python-can-remote is not importable: {exc}'
    return True, ''


def free_port(host: str = '127.0.0.1') -> int:
    """A TCP port free on ``host`` now (the server itself prefers port 0 and reports its port)."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


# ----------------------------------------------------------------------------- the remote server

def _make_server(host: str, port: int, interface: str, channel: str, bitrate: int | None) -> Any:
    if not _is_loopback(host):
        msg = f'the remote CAN server binds loopback only, got host {host!r}'
        raise CanLayerInitializationError(msg)
    if interface == 'remote':
        msg = 'the remote CAN server cannot serve a remote bus'
        raise CanLayerInitializationError(msg)
    ok, why = remote_available()
    if not ok:
        raise CanLayerInitializationError(why)
    from can_remote import RemoteServer
    config: dict[str, Any] = {'interface': interface, 'channel': channel}
    if bitrate is not None and interface != 'virtual':
        config['bitrate'] = bitrate
    try:
        return RemoteServer(host, port, **config)
    except OSError as exc:
        msg = f'cannot start the remote CAN server on {host}:{port}: {exc}'
        raise CanLayerInitializationError(msg) from exc


def serve(host: str = '127.0.0.1', port: int = 0, interface: str = 'virtual', channel: str = 'walker',
          bitrate: int | None = None, ready: Callable[[str], None] | None = None) -> None:
    """Serve ``interface:channel`` over python-can-remote on host:port until interrupted (blocking).

    Each client gets its own bus on the server's side; with the virtual
    interface they all meet on one virtual channel. ``ready(url)`` is called
    once the socket listens (port 0: the system picks a free port).
    """
    server = _make_server(host, port, interface, channel, bitrate)
    url = f'ws://{host}:{server.server_port}/'
    if ready is not None:
        ready(url)
    try:
        server.serve_forever(poll_interval=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


class RemoteServerThread:
    """A python-can-remote server in a thread of this process (for tools; tests prefer the process)."""

    def __init__(self, host: str = '127.0.0.1', port: int = 0, interface: str = 'virtual',
                 channel: str = 'walker', bitrate: int | None = None) -> None:
        """Bind now (port 0: a free one); serving starts with :meth:`start`."""
        self._server = _make_server(host, port, interface, channel, bitrate)
        self.url = f'ws://{host}:{self._server.server_port}/'
        self._thread: threading.Thread | None = None

    def start(self) -> Self:
        """Serve in a daemon thread."""
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={'poll_interval': 0.1},
                                        name='can-remote server', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the socket."""
        self._server.shutdown()
        self._server.server_close()
        if self._thread is not None:
            self._thread.join(2.0)

    def __enter__(self) -> Self:
        """Start."""
        return self.start()

    def __exit__(self, *exc: object) -> None:
        """Stop."""
        self.stop()


class RemoteServerProcess:
    """A python-can-remote server in a child process on 127.0.0.1 (``python -m walkassist_ros.can serve``).

    ``start()`` waits until the child reports its URL (the port it bound,
    free by construction with port 0); ``stop()`` ends that child only.
    """

    def __init__(self, host: str = '127.0.0.1', port: int = 0, interface: str = 'virtual',
                 channel: str = 'walker', bitrate: int | None = None, *, python: str | None = None) -> None:
        """Remember the parameters; nothing runs yet."""
        if not _is_loopback(host):
            msg = f'the remote CAN server binds loopback only, got host {host!r}'
            raise CanLayerInitializationError(msg)
        self.host, self.port, self.interface, self.channel, self.bitrate = host, port, interface, channel, bitrate
        self.python = python or sys.executable
        self.url: str | None = None
        self.proc: subprocess.Popen[str] | None = None

    def command(self) -> list[str]:
        """The child's command line."""
        cmd = [self.python, '-m', 'walkassist_ros.can', 'serve', '--host', self.host,
               '--port', str(self.port), '--interface', self.interface, '--channel', self.channel]
        if self.bitrate is not None:
            cmd += ['--bitrate', str(self.bitrate)]
        return cmd

    def start(self, timeout: float = 10.0) -> Self:
        """Start the child and wait for its URL; CanLayerInitializationError with its output if it fails."""
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env['PYTHONPATH'] = root + (os.pathsep + env['PYTHONPATH'] if env.get('PYTHONPATH') else '')
        env['PYTHONUNBUFFERED'] = '1'
        self.proc = subprocess.Popen(self.command(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=env)
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout
        lines: list[str] = []
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
            if not r:
                break
            line = self.proc.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip())
            if line.startswith('serving '):
                self.url = line.split()[1]
                threading.Thread(target=self._drain, daemon=True).start()
                return self
        self.stop()
        msg = 'the remote CAN server did not start: ' + (' | '.join(lines[-5:]) or 'no output')
        raise CanLayerInitializationError(msg)

    def _drain(self) -> None:
        proc = self.proc
        if proc is None or proc.stdout is None:
            return
        try:
            for _ in proc.stdout:
                pass
        except (OSError, ValueError):
            pass

    def stop(self) -> None:
        """Terminate the child (kill it if it does not go within 3 s)."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(3.0)
        if proc.stdout is not None:
            try:
                proc.stdout.close()
            except OSError:
                pass

    def __enter__(self) -> Self:
        """Start."""
        return self.start()

    def __exit__(self, *exc: object) -> None:
        """Stop."""
        self.stop()
