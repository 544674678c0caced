"""The in-process bus behind interface ``virtual``: python-can's virtual bus, with a cheaper send.

:class:`InProcessBus` is a ``can.interfaces.virtual.VirtualBus`` (it meets every other
virtual bus of the process on the same channel, a plain ``can.Bus(interface='virtual')``
included) whose :meth:`~InProcessBus.send` delivers the same frames with two costs fewer:

* each receiver's copy of a frame is a new ``can.Message`` with a copy of the payload
  (what ``Message.__deepcopy__`` builds, without ``copy.deepcopy``'s machinery: the
  fields are numbers, flags and a string, the payload the one mutable part);
* a receiver may declare, with :meth:`~InProcessBus.skip`, the data frames (arbitration id,
  extended flag) it ignores anyway: its queue refuses them, whoever sends them (a sending
  :class:`InProcessBus` does not even copy them), so that its receive thread does not wake
  for them. This acts where a CAN controller's acceptance filter does, in front of the
  receiver; error and remote frames are always delivered.

On a *synchronous* channel (:func:`set_synchronous`: the node graph in one process on
simulated time, :mod:`walkassist_ros.session.can_graph`) a receiver that registered a handler
(:meth:`InProcessBus.deliver_to`; the bus workers of :mod:`walkassist_ros.can.worker` do) gets
the frames of an in-process sender in the sender's thread, before ``send`` returns, instead
of through its queue and its Notifier thread: the exchange of frames between the nodes then
waits for no thread wake-up and no longer depends on how the threads are scheduled. Its
Notifier still reads the queue, where a plain virtual bus's frames arrive.

Timestamps (``time.time()`` at the send, unless ``preserve_timestamps``), ``channel``,
``is_rx``, the order of delivery and the blocking of a full queue are the virtual bus's.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import can
from can.interfaces.virtual import VirtualBus, channels, channels_lock

__all__ = ['FrameKey', 'InProcessBus', 'is_synchronous', 'set_synchronous']

log = logging.getLogger(__name__)

_sync_lock = threading.Lock()
_synchronous: set[Any] = set()


def set_synchronous(channel: Any, on: bool = True) -> None:
    """Deliver the frames of in-process senders on ``channel`` in the sender's thread (``on``), or not."""
    with _sync_lock:
        if on:
            _synchronous.add(channel)
        else:
            _synchronous.discard(channel)


def is_synchronous(channel: Any) -> bool:
    """True if ``channel`` is synchronous (:func:`set_synchronous`)."""
    with _sync_lock:
        return channel in _synchronous


#: A data frame's (arbitration id, extended id).
FrameKey = tuple[int, bool]


class _ReceiveQueue(queue.Queue):  # type: ignore[type-arg]
    """A receiver's queue on the channel, with the data frames its bus ignores."""

    def __init__(self, owner: VirtualBus, maxsize: int = 0) -> None:
        super().__init__(maxsize)
        self.owner = owner
        self.skip: frozenset[FrameKey] = frozenset()
        #: On a synchronous channel: called with each frame of an in-process sender, in its thread.
        self.handler: Callable[[can.Message], None] | None = None

    def put(self, item: can.Message, block: bool = True, timeout: float | None = None) -> None:
        """Queue a frame, unless it is a data frame the bus skips (whoever sends it: a plain virtual bus too)."""
        if self.skip and not (item.is_error_frame or item.is_remote_frame) \
                and (item.arbitration_id, item.is_extended_id) in self.skip:
            return
        super().put(item, block, timeout)


class InProcessBus(VirtualBus):
    """python-can's virtual bus with a copy per receiver that is cheap and receivers' skip sets; see the module doc."""

    def __init__(self, channel: Any = 'channel-0', receive_own_messages: bool = False, rx_queue_size: int = 0,
                 preserve_timestamps: bool = False, **kwargs: Any) -> None:
        """Join ``channel`` as the virtual bus does (the keyword arguments are its)."""
        super().__init__(channel, receive_own_messages=receive_own_messages, rx_queue_size=rx_queue_size,
                         preserve_timestamps=preserve_timestamps, **kwargs)
        own: _ReceiveQueue = _ReceiveQueue(self, rx_queue_size)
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
    def synchronous(self) -> bool:
        """True if this bus's channel delivers in the sender's thread: see set_synchronous."""
        return is_synchronous(self.channel_id)

    def deliver_to(self, handler: Callable[[can.Message], None] | None) -> None:
        """Hand in-process senders' frames to ``handler`` in their thread (None: through the queue again).

        ``handler`` must not raise (what it raises is logged) and takes any locks it needs itself:
        senders in several threads may call it at once.
        """
        assert isinstance(self.queue, _ReceiveQueue)
        self.queue.handler = handler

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
            handler = getattr(bus_queue, 'handler', None)
            if handler is not None:
                owner = bus_queue.owner
                if owner._filters is None or owner._matches_filters(copy):  # noqa: SLF001 - its recv()'s filter
                    try:
                        handler(copy)
                    except Exception:
                        log.exception('in-process delivery of 0x%X failed', msg.arbitration_id)
                continue
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            text = 'Could not send message to one or more recipients'
            raise can.CanOperationError(text)

    def shutdown(self) -> None:
        """Leave the channel (and forget it is synchronous when it was the last bus on it)."""
        if self._open:
            self.deliver_to(None)
        super().shutdown()
        with channels_lock:
            last = self.channel_id not in channels
        if last:
            set_synchronous(self.channel_id, False)
