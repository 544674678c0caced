"""The walker's frames crafted and read independently of ``walkassist_ros.can``: cantools on config/walker.dbc.

A drive integrator's view of the bus: the frames are built with cantools from the shipped DBC,
the rolling counter and the CRC-8/SAE-J1850 checksum (poly 0x1D, init 0xFF, xorout 0xFF, over
the two little-endian id bytes and every payload byte but the checksum) are computed here, and
the driver's command frames are decoded and checked the same way. Nothing here imports the
package's CAN layer, so a bug there cannot hide in the test's frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import can
import cantools

__all__ = ['DBC', 'COUNTS_PER_REV', 'Frames', 'TorqueFrame', 'crc8_j1850']

#: The shipped CAN database.
DBC = Path(__file__).resolve().parents[2] / 'config' / 'walker.dbc'
#: Encoder counts per wheel revolution of the shipped configuration.
COUNTS_PER_REV = 4096

_DRIVE = {'right': 'DriveR', 'left': 'DriveL'}


def crc8_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850: polynomial 0x1D, init 0xFF, no reflection, final xor 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@dataclass(frozen=True)
class TorqueFrame:
    """A decoded command frame: which wheel, torque [N m], holding brake, counter."""

    wheel: str
    torque: float
    hold: bool
    counter: int


class Frames:
    """Encode device frames and decode command frames of the DBC, with counter and checksum."""

    def __init__(self, path: Path = DBC) -> None:
        """Load ``path`` with cantools (strict)."""
        self.db = cantools.database.load_file(str(path), strict=True)
        self._counters: dict[str, int] = {}
        #: Unwrapped encoder counts per wheel, as the drive keeps them.
        self.position: dict[str, float] = {'right': 0.0, 'left': 0.0}

    def _checksum_byte(self, name: str) -> int:
        sig = self.db.get_message_by_name(name).get_signal_by_name('Checksum')
        return sig.start // 8

    def encode(self, name: str, *, counter: int | None = None, corrupt: bool = False, **values: float) -> can.Message:
        """Frame ``name`` with ``values`` (physical; others 0), the next counter (or ``counter``), the CRC."""
        msg = self.db.get_message_by_name(name)
        data = {s.name: 0 for s in msg.signals}
        data.update(values)
        c = self._counters.get(name, -1) + 1 if counter is None else counter
        self._counters[name] = c
        data['Counter'] = c % 16
        payload = bytearray(msg.encode(data, scaling=True, strict=True))
        i = self._checksum_byte(name)
        fid = msg.frame_id
        payload[i] = crc8_j1850(bytes((fid & 0xFF, fid >> 8)) + bytes(payload[:i] + payload[i + 1:]))
        if corrupt:
            payload[i] ^= 0x5A
        return can.Message(arbitration_id=fid, data=bytes(payload), is_extended_id=False, dlc=len(payload))

    def feedback(self, wheel: str, velocity: float, *, position: float | None = None, dt: float = 0.01,
                 corrupt: bool = False, **status: int) -> can.Message:
        """A feedback frame: the wheel moved by velocity * dt [rad] (or is at ``position`` rad); status bits.

        Defaults: Enabled=1, every other bit 0 (BrakeEngaged, WatchdogTripped, TorqueLimited, Fault*).
        """
        if position is None:
            self.position[wheel] += velocity * dt
        else:
            self.position[wheel] = position
        counts = math.floor(self.position[wheel] / (2.0 * math.pi) * COUNTS_PER_REV)
        counts = (counts + (1 << 23)) % (1 << 24) - (1 << 23)
        bits = {'Enabled': 1, **status}
        return self.encode(f'{_DRIVE[wheel]}_Feedback', corrupt=corrupt, Position=counts,
                           Velocity=round(velocity, 3), **bits)

    def heartbeat(self, wheel: str, state: str = 'Operational') -> can.Message:
        """A heartbeat frame with ``State`` by its VAL_ name."""
        name = f'{_DRIVE[wheel]}_Heartbeat'
        table = {str(v): k for k, v in self.db.get_message_by_name(name).get_signal_by_name('State').choices.items()}
        return self.encode(name, State=table[state])

    def decode_command(self, msg: can.Message) -> TorqueFrame | None:
        """A DriveR_Cmd / DriveL_Cmd frame checked (DLC, CRC) and decoded; None for any other id."""
        try:
            m = self.db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            return None
        if not m.name.endswith('_Cmd'):
            return None
        data = bytes(msg.data)
        assert len(data) == m.length, f'{m.name}: {len(data)} bytes, DBC says {m.length}'
        i = self._checksum_byte(m.name)
        fid = m.frame_id
        want = crc8_j1850(bytes((fid & 0xFF, fid >> 8)) + data[:i] + data[i + 1:])
        assert data[i] == want, f'{m.name}: checksum 0x{data[i]:02X}, expected 0x{want:02X}'
        v = m.decode(data, decode_choices=False, scaling=True)
        wheel = 'right' if m.name.startswith('DriveR') else 'left'
        return TorqueFrame(wheel, float(v['Torque']), bool(v['Hold']), int(v['Counter']))

    def frame_id(self, name: str) -> int:
        """The id of frame ``name``."""
        return int(self.db.get_message_by_name(name).frame_id)
