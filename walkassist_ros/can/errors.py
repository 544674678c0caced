"""Errors of the CAN layer, split as python-can splits its own.

* :class:`CanLayerInitializationError`: set-up cannot proceed (the DBC is
  unreadable or lacks a frame or signal the layout names, a parameter is out
  of range, the bus cannot be opened). Raised by constructors and loaders only.
* :class:`CanLayerOperationError`: a single operation failed while running: a
  received frame is malformed (:class:`FrameError` and its subclasses), a value
  cannot be encoded, a send failed. The driver classifies these on its receive
  path and reports them; it never lets them escape its listener.
* :class:`CanLayerTimeoutError`: a device fell silent.

They are separate from python-can's ``can.CanError`` family on purpose: a
python-can error is about the bus, ours about the walker's protocol on it.
"""

from __future__ import annotations

__all__ = [
    'BringUpError', 'CanLayerError', 'CanLayerInitializationError', 'CanLayerOperationError', 'CanLayerTimeoutError',
    'ChecksumError', 'CounterError', 'DatabaseError', 'DeviceTimeoutError', 'EdsError', 'EncodeError',
    'FrameError', 'FrameFormatError', 'FrameLengthError', 'SendError', 'SignalRangeError',
    'UnknownFrameError',
]


class CanLayerError(Exception):
    """Base class of the CAN layer's errors."""


class CanLayerInitializationError(CanLayerError):
    """Set-up failed: database, layout, parameters or bus opening."""


class DatabaseError(CanLayerInitializationError, ValueError):
    """The CAN database cannot be read, or lacks or misdefines a frame or signal the layout needs."""


class CanLayerOperationError(CanLayerError):
    """One operation failed at run time (decode, encode, send)."""


class FrameError(CanLayerOperationError, ValueError):
    """A received frame is malformed; ``frame_id`` and ``frame`` (its DBC name or None) say which."""

    #: Short machine-readable kind, used as the fault key in reports.
    kind = 'malformed'

    def __init__(self, message: str, frame_id: int | None = None, frame: str | None = None) -> None:
        """Keep the frame's id and name beside the message."""
        super().__init__(message)
        self.frame_id = frame_id
        self.frame = frame


class UnknownFrameError(FrameError):
    """The arbitration id is not in the database."""

    kind = 'unknown_id'


class FrameFormatError(FrameError):
    """A remote, error, CAN FD or wrongly extended/standard frame where a data frame was expected."""

    kind = 'format'


class FrameLengthError(FrameError):
    """The DLC or the data length differs from the database's frame length."""

    kind = 'length'


class ChecksumError(FrameError):
    """The checksum byte does not match the payload."""

    kind = 'checksum'


class CounterError(FrameError):
    """The rolling counter did not advance by one: a repeated frame (``lost == 0``) or lost frames."""

    kind = 'counter'

    def __init__(self, message: str, frame_id: int | None = None, frame: str | None = None,
                 *, expected: int = 0, received: int = 0, lost: int = 0) -> None:
        """Keep the expected and received counter values and the number of frames lost."""
        super().__init__(message, frame_id, frame)
        self.expected = expected
        self.received = received
        self.lost = lost


class SignalRangeError(FrameError):
    """A decoded signal is non-finite or outside the range the database gives it."""

    kind = 'range'


class EncodeError(CanLayerOperationError, ValueError):
    """A value cannot be encoded: unknown frame or signal, non-finite, or out of the database's range."""


class SendError(CanLayerOperationError):
    """The bus refused a frame (python-can raised, e.g. ENOBUFS)."""


class CanLayerTimeoutError(CanLayerError, TimeoutError):
    """Something did not happen in time."""


class DeviceTimeoutError(CanLayerTimeoutError):
    """A device sent no valid frame for longer than its timeout."""


class EdsError(CanLayerInitializationError, ValueError):
    """An EDS file cannot be read, or lacks an object the CiA 402 master needs."""


class BringUpError(CanLayerInitializationError):
    """A CiA 402 drive could not be brought up: no answer, a refused or wrong setting, not a CiA 402 drive."""
