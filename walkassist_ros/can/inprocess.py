"""The in-process bus behind interface ``virtual``: python-can's virtual bus, with a cheaper send.

:class:`InProcessBus` is a ``can.interfaces.virtual.VirtualBus`` (it meets every other
virtual bus of the process on the same channel, a plain ``can.Bus(interface='virtual')``
included) whose :meth:`~InProcessBus.send` delivers the same frames with two costs fewer:

* each receiver's copy of a frame is a new ``can.Message`` with a copy of the payload
  (what ``Message.__deepcopy__`` builds, without ``copy.deepcopy``'s machinery: the
  fields are numbers, flags and a string, the payload the one mutable part);
* a receiver may declare, with :meth:`~InProcessBus.skip`, the data frames (arbitration id,
  extended flag) it ignores anyway: the sending :class:`InProcessBus` puts them in no queue
  of its, so that its receive thread does not wake for them. This acts where a CAN
  controller's acceptance filter does, in front of the receiver; error and remote frames are
  always delivered, and a plain virtual bus sending on the channel still delivers everything.

Timestamps (``time.time()`` at the send, unless ``preserve_timestamps``), ``channel``,
``is_rx``, the order of delivery and the blocking of a full queue are the virtual bus's.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Iterable
from typing import Any

import can
from can.interfaces.virtual import VirtualBus, channels_lock

__all__ = ['FrameKey', 'InProcessBus']

#: A data frame's (arbitration id, extended id).
FrameKey = tuple[int, bool]


class _ReceiveQueue(queue.Queue):  # type: ignore[type-arg]
    """A receiver's queue on the channel, with the data frames its bus ignores."""

    def __init__(self, maxsize: int = 0) -> None:
        super().__init__(maxsize)
        self.skip: frozenset[FrameKey] = frozenset()


class InProcessBus(VirtualBus):
    """python-can's virtual bus with a copy per receiver that is cheap and receivers' skip sets; see the module doc."""

    def __init__(self, channel: Any = 'channel-0', receive_own_messages: bool = False, rx_queue_size: int = 0,
                 preserve_timestamps: bool = False, **kwargs: Any) -> None:
        """Join ``channel`` as the virtual bus does (the keyword arguments are its)."""
        super().__init__(channel, receive_own_messages=receive_own_messages, rx_queue_size=rx_queue_size,
                         preserve_timestamps=preserve_timestamps, **kwargs)
        own: _ReceiveQueue = _ReceiveQueue(rx_queue_size)
        with channels_lock:
            for i, q in enumerate(self.channel):
                if q is self.queue:
                    self.channel[i] = own
                    break
            self.queue = own

    def skip(self, keys: Iterable[FrameKey]) -> None:
        """Receive no data frame with these (arbitration id, extended id) from an in-process sender (replaces any)."""
        assert isinstance(self.queue, _ReceiveQueue)
        self.queue.skip = frozenset((int(i), bool(e)) for i, e in keys)

    @property
    def skipped(self) -> frozenset[FrameKey]:
        """The data frames this bus does not receive from in-process senders."""
        return getattr(self.queue, 'skip', frozenset())

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus on the channel (and this one with ``receive_own_messages``)."""
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        key = None if (msg.is_error_frame or msg.is_remote_frame) else (msg.arbitration_id, msg.is_extended_id)
        all_sent = True
        for bus_queue in self.channel:
            own = bus_queue is self.queue
            if own and not self.receive_own_messages:
                continue
            skip = getattr(bus_queue, 'skip', None)
            if skip and key in skip:
                continue
            copy = can.Message(
                timestamp=timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, channel=self.channel_id,
                dlc=msg.dlc, data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=not own,
                bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator)
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            text = 'Could not send message to one or more recipients'
            raise can.CanOperationError(text)
