"""Tests of the frame protocol: the DBC, round trips, checksum, counter, malformed frames, the layout."""

from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from walkassist_ros.can.errors import (
    ChecksumError,
    CounterError,
    DatabaseError,
    EncodeError,
    FrameFormatError,
    FrameLengthError,
    SignalRangeError,
    UnknownFrameError,
)
from walkassist_ros.can.protocol import (
    DEFAULT_DBC,
    CounterCheck,
    FrameSpec,
    Layout,
    Protocol,
    crc8_sae_j1850,
)

#: The frames of the shipped DBC: name -> (id, DLC, cycle time [s]).
FRAMES = {
    'DriveR_Cmd': (0x110, 4, 0.01), 'DriveL_Cmd': (0x111, 4, 0.01),
    'HandleForce': (0x120, 4, 0.01), 'SlopeSensor': (0x130, 8, 0.01),
    'DriveR_Feedback': (0x140, 8, 0.01), 'DriveL_Feedback': (0x141, 8, 0.01),
    'DriveR_Heartbeat': (0x160, 3, 0.1), 'DriveL_Heartbeat': (0x161, 3, 0.1),
}


def sample(p: Protocol, name: str, frac: float = 0.37) -> dict[str, float]:
    """Values inside every signal's range (counter and checksum left out)."""
    spec = p.frame(name)
    out = {}
    for s in spec.signals:
        if s in (spec.counter, spec.checksum):
            continue
        lo, hi = spec.ranges[s]
        sig = spec.message.get_signal_by_name(s)
        v = lo + frac * (hi - lo)
        out[s] = round(v) if sig.scale == 1 else v
    return out


def test_crc8_check_value() -> None:
    """CRC-8/SAE-J1850 gives its catalogue check value 0x4B for '123456789'."""
    assert crc8_sae_j1850(b'123456789') == 0x4B


def test_dbc_frames_ids_and_cycle_times(protocol: Protocol) -> None:
    """The shipped DBC has the documented frames, each with a counter and a byte-aligned checksum."""
    got = {s.name: (s.frame_id, s.length, s.cycle_time) for s in protocol.frames}
    assert got == FRAMES
    for spec in protocol.frames:
        assert spec.counter == 'Counter' and spec.counter_modulus == 16
        assert spec.checksum == 'Checksum' and spec.checksum_byte == spec.length - 1
    assert protocol.bitrate == 500000


@pytest.mark.parametrize('name', sorted(FRAMES))
@pytest.mark.parametrize('frac', [0.0, 0.37, 1.0])
def test_round_trip_every_frame(protocol: Protocol, name: str, frac: float) -> None:
    """Every frame decodes to what was encoded, to within half a scale step, at its range ends too."""
    values = sample(protocol, name, frac)
    msg = protocol.encode(name, values, counter=7)
    spec = protocol.frame(name)
    assert msg.arbitration_id == spec.frame_id and msg.dlc == spec.length and not msg.is_extended_id
    dec = protocol.decode(msg)
    assert dec.spec.name == name and dec.counter == 7
    for k, v in values.items():
        scale = spec.message.get_signal_by_name(k).scale
        assert dec.values[k] == pytest.approx(v, abs=scale / 2 + 1e-12)


def test_missing_signals_encode_as_zero(protocol: Protocol) -> None:
    """Signals left out of an encode are 0 (a DBC may gain signals without breaking the code)."""
    dec = protocol.decode(protocol.encode('DriveR_Cmd', {'Torque': 1.0}, 0))
    assert dec.values['Hold'] == 0 and dec.values['Torque'] == pytest.approx(1.0)


def test_bad_checksum(protocol: Protocol) -> None:
    """A flipped payload bit fails the checksum."""
    msg = protocol.encode('HandleForce', {'Force': 12.5}, 1)
    data = bytearray(msg.data)
    data[0] ^= 0x01
    msg.data = data
    with pytest.raises(ChecksumError, match=r'HandleForce \(0x120\): checksum 0x.., payload gives 0x..'):
        protocol.decode(msg)


def test_checksum_covers_the_id(protocol: Protocol) -> None:
    """The right drive's command payload sent with the left drive's id fails the checksum."""
    msg = protocol.encode('DriveR_Cmd', {'Torque': 2.0}, 3)
    msg.arbitration_id = protocol.frame('DriveL_Cmd').frame_id
    with pytest.raises(ChecksumError, match='DriveL_Cmd'):
        protocol.decode(msg)


def test_counter_sequence_repeat_jump_and_resync(protocol: Protocol) -> None:
    """The counter runs 0..15 and wraps; a repeat and a jump raise; the next frame in sequence passes."""
    check = CounterCheck()
    for i in range(20):
        check.check(protocol.decode(protocol.encode('SlopeSensor', {}, i)))
    with pytest.raises(CounterError, match=r'counter repeated \(3\)') as info:
        check.check(protocol.decode(protocol.encode('SlopeSensor', {}, 19)))
    assert info.value.lost == 0
    with pytest.raises(CounterError, match=r'jumped from 3 to 6, 2 frame\(s\) lost') as info:
        check.check(protocol.decode(protocol.encode('SlopeSensor', {}, 22)))
    assert (info.value.expected, info.value.received, info.value.lost) == (4, 6, 2)
    check.check(protocol.decode(protocol.encode('SlopeSensor', {}, 23)))


def test_unknown_id(protocol: Protocol) -> None:
    """An id the DBC does not know is an UnknownFrameError, standard or extended."""
    with pytest.raises(UnknownFrameError, match='unknown standard id 0x555'):
        protocol.decode(can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False))
    with pytest.raises(UnknownFrameError, match='unknown extended id 0x110'):
        protocol.decode(can.Message(arbitration_id=0x110, data=bytes(4), is_extended_id=True))


@pytest.mark.parametrize('length', [0, 3, 5, 8])
def test_wrong_dlc(protocol: Protocol, length: int) -> None:
    """A command frame (DLC 4) of any other length is a FrameLengthError."""
    msg = can.Message(arbitration_id=0x110, data=bytes(length), is_extended_id=False)
    with pytest.raises(FrameLengthError, match=rf'DriveR_Cmd \(0x110\): DLC {length} .* expected 4'):
        protocol.decode(msg)


def test_dlc_disagreeing_with_data(protocol: Protocol) -> None:
    """A DLC that says 4 over 3 data bytes is a FrameLengthError."""
    msg = can.Message(arbitration_id=0x110, data=bytes(3), is_extended_id=False, check=False)
    msg.dlc = 4
    with pytest.raises(FrameLengthError, match='DLC 4 with 3 data bytes'):
        protocol.decode(msg)


def test_error_remote_and_fd_frames_are_not_data(protocol: Protocol) -> None:
    """Error, remote and CAN FD frames are FrameFormatErrors."""
    with pytest.raises(FrameFormatError, match='error frame'):
        protocol.decode(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8), is_extended_id=False))
    with pytest.raises(FrameFormatError, match='remote frame'):
        protocol.decode(can.Message(arbitration_id=0x110, is_remote_frame=True, dlc=4, is_extended_id=False))
    with pytest.raises(FrameFormatError, match='CAN FD'):
        protocol.decode(can.Message(arbitration_id=0x110, is_fd=True, data=bytes(4), is_extended_id=False))


def test_out_of_range_value(protocol: Protocol) -> None:
    """A raw velocity of 32.767 rad/s (DBC range +-30) with a valid checksum is a SignalRangeError."""
    spec = protocol.frame('DriveR_Feedback')
    data = bytearray(8)
    data[3], data[4] = 0xFF, 0x7F  # Velocity raw 32767 at bits 24..39
    data[7] = protocol.checksum(spec, data)
    msg = can.Message(arbitration_id=spec.frame_id, data=bytes(data), is_extended_id=False)
    with pytest.raises(SignalRangeError, match=r'DriveR_Feedback.Velocity: 32.767 rad/s outside \[-30, 30\]'):
        protocol.decode(msg)


def test_non_finite_value(tmp_path: Path) -> None:
    """A NaN in an IEEE float signal (a user's DBC may have them) is a SignalRangeError."""
    text = DEFAULT_DBC.read_text()
    text = text.replace('BO_ 353 DriveL_Heartbeat: 3 DriveL', 'BO_ 1795 Extra: 5 DriveL\n'
                        ' SG_ Value : 0|32@1- (1,0) [-100|100] "" Controller\n'
                        ' SG_ Checksum : 32|8@1+ (1,0) [0|255] "" Controller\n\n'
                        'BO_ 353 DriveL_Heartbeat: 3 DriveL')
    text += 'SIG_VALTYPE_ 1795 Value : 1;\n'
    path = tmp_path / 'float.dbc'
    path.write_text(text)
    p = Protocol.load(path)
    spec = p.frame('Extra')
    data = bytearray(struct.pack('<f', math.nan)) + bytearray(1)
    data[4] = p.checksum(spec, data)
    with pytest.raises(SignalRangeError, match='Extra.Value: non-finite value nan'):
        p.decode(can.Message(arbitration_id=1795, data=bytes(data), is_extended_id=False))


@pytest.mark.parametrize(('values', 'pattern'), [
    ({'Torque': math.nan}, 'non-finite'),
    ({'Torque': 25.0}, 'smaller than or equal to 20'),
    ({'Speed': 1.0}, "no signal 'Speed'"),
    ({'Torque': 'x'}, 'not a number'),
])
def test_encode_errors(protocol: Protocol, values: dict, pattern: str) -> None:
    """Encoding a non-finite, out-of-range, unknown or non-numeric value is an EncodeError."""
    with pytest.raises(EncodeError, match=pattern):
        protocol.encode('DriveR_Cmd', values, 0)


def test_encode_unknown_frame(protocol: Protocol) -> None:
    """Encoding a frame the DBC lacks is an EncodeError."""
    with pytest.raises(EncodeError, match="unknown frame 'Nope'"):
        protocol.encode('Nope', {}, 0)


def test_missing_file() -> None:
    """A DBC path that does not exist is a DatabaseError."""
    with pytest.raises(DatabaseError, match='CAN database not found'):
        Protocol.load('/nonexistent/walker.dbc')


def test_layout_names_a_missing_frame_or_signal() -> None:
    """A layout naming a frame or signal that the DBC lacks is refused with the names."""
    with pytest.raises(DatabaseError, match="drive_left command: frame 'Nope' is not in the CAN database"):
        Protocol.load(layout={'drive_left': {'command': 'Nope'}})
    with pytest.raises(DatabaseError, match=r"force data: frame 'HandleForce' lacks signal\(s\) \['Push'\]"):
        Protocol.load(layout={'force': {'force': 'Push'}})
    with pytest.raises(DatabaseError, match="unknown CAN layout key 'speed'"):
        Protocol.load(layout={'speed': 1})
    with pytest.raises(DatabaseError, match="unknown checksum algorithm 'md5'"):
        Protocol.load(layout={'checksum_algorithm': 'md5'})


def test_checksum_must_be_byte_aligned(tmp_path: Path) -> None:
    """A checksum signal that is not a whole byte is refused."""
    text = DEFAULT_DBC.read_text().replace(
        ' SG_ Checksum : 16|8@1+ (1,0) [0|255] "" Controller\n\nBO_ 353',
        ' SG_ Checksum : 12|8@1+ (1,0) [0|255] "" Controller\n\nBO_ 353', 1)
    path = tmp_path / 'bad.dbc'
    path.write_text(text)
    with pytest.raises(DatabaseError, match='byte-aligned 8-bit'):
        Protocol.load(path)


def test_other_hardware_edits_dbc_and_layout_only(tmp_path: Path) -> None:
    """Renamed frames, new ids, scales and a sum8 checksum: a DBC edit and layout parameters, no code."""
    text = DEFAULT_DBC.read_text()
    text = text.replace('BO_ 272 DriveR_Cmd:', 'BO_ 800 RightMotorCommand:').replace(
        'BA_ "GenMsgCycleTime" BO_ 272 10;', 'BA_ "GenMsgCycleTime" BO_ 800 20;').replace(
        'CM_ BO_ 272 ', 'CM_ BO_ 800 ').replace('CM_ SG_ 272 ', 'CM_ SG_ 800 ').replace(
        'SG_ Force : 0|16@1- (0.01,0) [-300|300] "N"', 'SG_ Push : 0|16@1- (0.1,0) [-1000|1000] "N"')
    path = tmp_path / 'other.dbc'
    path.write_text(text)
    p = Protocol.load(path, {'drive_right': {'command': 'RightMotorCommand'}, 'force': {'force': 'Push'},
                             'checksum_algorithm': 'sum8'})
    spec = p.frame('RightMotorCommand')
    assert (spec.frame_id, spec.cycle_time) == (800, 0.02)
    assert p.role('RightMotorCommand') == ('drive_right', 'command')
    msg = p.encode('HandleForce', {'Push': 512.3}, 2)
    assert msg.data[3] == (sum(msg.data[:3]) + 0x20 + 0x01) & 0xFF
    assert p.decode(msg).values['Push'] == pytest.approx(512.3)
    assert isinstance(Layout.from_mapping({'drive_right': {'fault_states': ['Fault', '3']}}).drive_right.fault_states,
                      tuple)


def _strict_only(spec: FrameSpec) -> FrameSpec:
    """The frame with a range test no value passes: every encode goes through cantools' strict encode."""
    return dataclasses.replace(spec, encode_bounds=((spec.signals[0], math.inf, -math.inf),))


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_encode_gives_the_strict_encode_s_bytes_and_errors(protocol: Protocol, data: st.DataObject) -> None:
    """Any values, in range, at the edges or beyond: the same payload as cantools' strict encode, or its error."""
    spec = data.draw(st.sampled_from(protocol.frames))
    values: dict[str, float] = {}
    for name in spec.signals:
        if name in (spec.counter, spec.checksum):
            continue
        sig = spec.message.get_signal_by_name(name)
        lo, hi = spec.ranges.get(name, (0.0, 1.0))
        eps = abs(sig.scale) * 1e-6
        edge = st.sampled_from([lo, hi, lo - 0.5 * eps, hi + 0.5 * eps, lo - 2 * eps, hi + 2 * eps, lo - sig.scale])
        inside = st.floats(lo, hi) if sig.is_float or sig.scale != 1 else st.integers(int(lo), int(hi))
        values[name] = data.draw(st.one_of(inside, edge))
    counter = data.draw(st.integers(0, 1000))
    try:
        want = protocol.encode(_strict_only(spec), values, counter)
    except EncodeError as err:
        with pytest.raises(EncodeError) as got:
            protocol.encode(spec, values, counter)
        assert str(got.value) == str(err)
        return
    msg = protocol.encode(spec, values, counter)
    assert bytes(msg.data) == bytes(want.data) and msg.dlc == want.dlc and msg.arbitration_id == want.arbitration_id


def test_values_in_range_skip_the_strict_test(protocol: Protocol, monkeypatch: pytest.MonkeyPatch) -> None:
    """The strict test of cantools (a look-up per signal per frame) runs only for a value outside the range."""
    calls = []
    spec = protocol.frame('DriveR_Cmd')
    original = type(spec.message).assert_signals_encodable

    def counted(self: Any, *args: Any, **kwargs: Any) -> None:
        calls.append(self.name)
        original(self, *args, **kwargs)

    monkeypatch.setattr(type(spec.message), 'assert_signals_encodable', counted)
    protocol.encode(spec, {'Torque': 1.25, 'Hold': 0}, 3)
    protocol.encode('DriveR_Feedback', sample(protocol, 'DriveR_Feedback'), 3)
    assert calls == []
    with pytest.raises(EncodeError, match='smaller than or equal to 20'):
        protocol.encode(spec, {'Torque': 25.0}, 0)
    assert calls == ['DriveR_Cmd']
