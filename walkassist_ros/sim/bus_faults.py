"""The simulated walker's faults on the CAN bus: which devices' frames a bus fault hits, and a tap on what is sent.

A bus fault (``faults.can.*`` of the mock) acts on devices (the protocol's FORCE, SLOPE and
the two drives); a stream fault that drops or holds back a sample silences that stream's
device. :func:`compose_faults` merges both with the faults injected by hand into the
:class:`~walkassist_ros.can.emulator.EmulatorFaults` the emulator applies.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

import can

from walkassist_ros.can.emulator import EmulatorFaults
from walkassist_ros.can.protocol import DEVICES, DRIVES, FORCE, SLOPE, Protocol
from walkassist_ros.sim.faults import Window

__all__ = ['CAN_FAULTS', 'STREAM_DEVICES', 'SendTap', 'can_fault_now', 'compose_faults', 'feedback_intact']

#: Bus-level faults (parameter faults.can.kind).
CAN_FAULTS = ('silent', 'bad_checksum', 'counter_jump', 'wrong_dlc', 'fault_bits', 'bus_off')
#: Device of each sample stream (sim/devices.py STREAMS) on the bus.
STREAM_DEVICES: dict[str, tuple[str, ...]] = {'user_force': (FORCE,), 'imu': (SLOPE,), 'wheel_states': DRIVES}


def can_fault_now(kind: str, device: str, window: Window, t: float) -> tuple[str, tuple[str, ...]] | None:
    """The bus fault ``kind`` ('' : none) on ``device`` acting at walk time ``t`` [s]: (kind, devices), or None.

    ``device``: a device of the protocol, ``drives`` (both) or ``all``; ``window``: when it acts.
    """
    if not kind or not window.active(t):
        return None
    devices = DRIVES if device == 'drives' else DEVICES if device == 'all' else (device,)
    return kind, devices


def compose_faults(injected: EmulatorFaults, emitted: Collection[str],
                   fault: tuple[str, tuple[str, ...]] | None, protocol: Protocol) -> EmulatorFaults:
    """The faults of this tick: ``injected`` (kept as it is), the streams not ``emitted`` silent, and ``fault``."""
    inj = injected
    out = EmulatorFaults(silent=set(inj.silent), bad_checksum=set(inj.bad_checksum),
                         counter_jump=set(inj.counter_jump), wrong_dlc=set(inj.wrong_dlc),
                         fault_bits={k: set(v) for k, v in inj.fault_bits.items()})
    for topic, devices in STREAM_DEVICES.items():
        if topic not in emitted:  # dropped or held back by a stream fault: the device says nothing
            out.silent |= set(devices)
    if fault is not None:
        kind, devices = fault
        if kind in ('silent', 'bus_off'):
            out.silent |= set(DEVICES if kind == 'bus_off' else devices)
        elif kind == 'fault_bits':
            for dev in devices:
                spec = next(iter(protocol.frames_of(dev).values()))
                primary = [f for r, f in protocol.frames_of(dev).items() if r in ('feedback', 'data')]
                bits = (primary[0] if primary else spec).fault_signals
                if bits:
                    out.fault_bits.setdefault(dev, set()).add(bits[0])
        else:
            getattr(out, kind).update(devices)
    return out


def feedback_intact(faults: EmulatorFaults, protocol: Protocol) -> bool:
    """Both drives' feedback frames go out unharmed under ``faults`` (so the driver will publish and answer)."""
    lay = protocol.layout
    for dev in DRIVES:
        spec = protocol.frame(lay.drive(dev).feedback)
        for which in (faults.silent, faults.bad_checksum, faults.counter_jump, faults.wrong_dlc):
            if faults.hits(which, spec, dev):
                return False
        if faults.fault_bits.get(dev):
            return False
    return True


class SendTap:
    """The emulator's bus for sending: notes the id of every frame sent, then sends it on the real bus."""

    def __init__(self, bus: can.BusABC, sent: set[int]) -> None:
        """Sends go to ``bus``; their arbitration ids into ``sent``."""
        self._bus = bus
        self._sent = sent

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` on the real bus and note its id."""
        self._bus.send(msg, timeout)
        self._sent.add(msg.arbitration_id)

    def __getattr__(self, name: str) -> Any:
        """Everything else is the real bus's."""
        return getattr(self._bus, name)
