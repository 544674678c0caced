"""A bag :class:`~walkassist_ros.bag.writer.Writer` in a child process: the caller hands records over, the child writes.

For a hot loop on a machine with a core to spare (the replay): appending a record here
is a list append; batches of records go to the child (``python -m walkassist_ros.bag.piped``,
started by :meth:`PipedWriter.open`) through a pipe, pickled, and the child makes the same
:class:`Writer` calls in the same order, so the bag is byte for byte the one a Writer in
this process writes. Opening and adding a topic wait for the child's answer (their
WriterError is raised at once, as a Writer's); an error while writing records (a full
disk) is raised by the next hand-over or by :meth:`PipedWriter.close`.

The records cross the pipe once; the child holds no reference to the caller's objects.
"""

from __future__ import annotations

import io
import os
import pickle
import struct
import subprocess
import sys
from collections.abc import Callable, Iterable, Sequence
from typing import IO, Any

from .errors import WriterError
from .metadata import qos_dicts
from .writer import Writer

__all__ = ['PipedWriter']

#: Records handed over in one batch.
BATCH = 2048
_LEN = struct.Struct('<Q')
# operations (the first item of a tuple in a batch): a record is (channel index, log time ns, data), the
# records of one log time (channel indexes, log time ns, datas)
_OPEN, _TOPIC, _SYNC, _CLOSE = -1, -2, -3, -4


def _send(fh: IO[bytes], obj: Any) -> None:
    payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    fh.write(_LEN.pack(len(payload)) + payload)
    fh.flush()


def _receive(fh: IO[bytes]) -> Any:
    head = fh.read(_LEN.size)
    if len(head) < _LEN.size:
        raise EOFError
    (n,) = _LEN.unpack(head)
    payload = fh.read(n)
    if len(payload) < n:
        raise EOFError
    return pickle.loads(payload)  # noqa: S301 - our own child process, over its own pipe


class PipedWriter:
    """The :class:`Writer` API that a replay uses (open, add_topic, appender, close), written by a child process."""

    def __init__(self, path: str | os.PathLike[str], **options: Any) -> None:
        """``path`` and the keyword options of :class:`Writer` (compression, flush_interval, trim, ...)."""
        self.path = path
        self._options = options
        self._proc: subprocess.Popen[bytes] | None = None
        self._batch: list[tuple[Any, ...]] = []
        self._channels: dict[str, int] = {}
        self._closed = False

    def open(self) -> PipedWriter:
        """Start the child and open the bag there (WriterError as :meth:`Writer.open` raises it)."""
        env = dict(os.environ)
        env['PYTHONPATH'] = os.pathsep.join(p for p in (os.path.dirname(os.path.dirname(os.path.dirname(
            os.path.abspath(__file__)))), env.get('PYTHONPATH', '')) if p)
        self._proc = subprocess.Popen([sys.executable, '-m', 'walkassist_ros.bag.piped'], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        self._call((_OPEN, os.fspath(self.path), self._options))
        return self

    def _pipe(self) -> subprocess.Popen[bytes]:
        if self._proc is None or self._closed:
            msg = f'bag {self.path} is not open' if not self._closed else f'bag {self.path} is closed'
            raise WriterError(msg)
        return self._proc

    def _hand_over(self, ops: list[tuple[Any, ...]]) -> None:
        proc = self._pipe()
        try:
            _send(proc.stdin, ops)  # type: ignore[arg-type]
        except (BrokenPipeError, OSError):
            raise self._ended() from None

    def _call(self, op: tuple[Any, ...]) -> Any:
        """Hand over what is pending and ``op``; wait for the child's answer (its WriterError raised here)."""
        batch, self._batch = self._batch, []
        self._hand_over([*batch, op])
        try:
            answer = _receive(self._pipe().stdout)  # type: ignore[arg-type]
        except EOFError:
            raise self._ended() from None
        if isinstance(answer, BaseException):
            raise answer
        return answer

    def _ended(self) -> WriterError:
        """The child is gone (or failed): its WriterError if it sent one, else one with the end of its stderr."""
        proc = self._proc
        self._closed = True
        out = err = b''
        if proc is not None:
            try:
                out, err = proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
        try:
            answer = _receive(io.BytesIO(out))
        except (EOFError, pickle.UnpicklingError):
            answer = None
        if isinstance(answer, WriterError):
            return answer
        text = err.decode(errors='replace').strip()[-500:] or 'no output'
        msg = f'bag {self.path}: the writer process ended ({text})'
        return WriterError(msg)

    def add_topic(self, name: str, msgtype: str, qos: Iterable[Any] = (), *, serialization_format: str = 'cdr',
                  type_description_hash: str | None = None) -> None:
        """:meth:`Writer.add_topic` in the child (waits for it: its WriterError is raised here)."""
        self._channels[name] = self._call((_TOPIC, name, msgtype, qos_dicts(qos), serialization_format,
                                           type_description_hash))

    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            msg = f'topic {topic} was not added to bag {self.path} (add_topic first)'
            raise WriterError(msg)
        return self._channels[topic]

    def appender(self, topic: str, *, locked: bool = True) -> Callable[[int, bytes], None]:
        """``append(log_time_ns, data)``: the record handed to the child with the next batch (data as given).

        ``locked`` is accepted for :meth:`Writer.appender`'s signature (one thread hands records over).
        """
        index = self._channel(topic)
        self._pipe()

        def append(log_time_ns: int, data: bytes) -> None:
            if log_time_ns < 0:
                msg = f'{topic}: negative log time {log_time_ns} ns'
                raise WriterError(msg)
            batch = self._batch
            batch.append((index, log_time_ns, data))
            if len(batch) >= BATCH:
                self._batch = []
                self._hand_over(batch)
        return append

    def batch_appender(self, topics: Sequence[str], *, locked: bool = True) -> Callable[[int, Sequence[bytes]], None]:
        """``append(log_time_ns, datas)``: ``datas[i]`` to ``topics[i]``, at one log time (as Writer.batch_appender)."""
        names = list(topics)
        channels = tuple(self._channel(t) for t in names)
        self._pipe()

        def append(log_time_ns: int, datas: Sequence[bytes]) -> None:
            if log_time_ns < 0 and names:
                msg = f'{names[0]}: negative log time {log_time_ns} ns'
                raise WriterError(msg)
            if len(datas) != len(channels):
                msg = f'{len(datas)} messages for {len(channels)} channels'
                raise WriterError(msg)
            batch = self._batch
            batch.append((channels, log_time_ns, tuple(datas)))
            if len(batch) >= BATCH:
                self._batch = []
                self._hand_over(batch)
        return append

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One record (as :meth:`Writer.write`, handed over with the next batch)."""
        self.appender(topic)(log_time_ns, data)

    def sync(self) -> None:
        """Hand over the rest and wait until the child has written every record (its WriterError raised here)."""
        self._call((_SYNC,))

    def close(self) -> None:
        """Hand over the rest, close the bag in the child, wait for it to end (its WriterError raised here)."""
        if self._closed or self._proc is None:
            self._closed = True
            return
        try:
            self._call((_CLOSE,))
        finally:
            self._closed = True
            proc = self._proc
            if proc.stdin is not None:
                try:
                    proc.stdin.close()  # the child ends at the end of its input
                except OSError:
                    pass
            if proc.poll() is None:
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            for fh in (proc.stdout, proc.stderr):
                if fh is not None:
                    fh.close()


def _serve(inp: IO[bytes], out: IO[bytes]) -> None:
    """The child: run the operations it receives on a Writer; answer opening, adding a topic, syncing and closing.

    A failed open or add_topic is answered with its WriterError and the child goes on (as a
    Writer does); a failed record stops the records (the rest are dropped) and its WriterError
    answers the next call, after which the bag is closed with what was written.
    """
    writer: Writer | None = None
    appenders: list[Callable[[int, bytes], None]] = []
    failed: WriterError | None = None
    while True:
        try:
            ops = _receive(inp)
        except EOFError:
            if writer is not None:
                writer.close()  # the caller went away: keep what it handed over
            return
        for op in ops:
            code = op[0]
            if type(code) is tuple:  # the messages of one log time (batch_appender)
                if failed is None:
                    try:
                        for channel, data in zip(code, op[2]):
                            appenders[channel](op[1], data)
                    except WriterError as err:
                        failed = err
                continue
            if code >= 0:
                if failed is None:
                    try:
                        appenders[code](op[1], op[2])
                    except WriterError as err:
                        failed = err
                continue
            if failed is not None:
                _send(out, failed)
                if writer is not None:
                    writer.close()
                return
            try:
                if code == _OPEN:
                    writer = Writer(op[1], **op[2])
                    writer.open()
                    answer: Any = None
                elif code == _TOPIC:
                    assert writer is not None
                    writer.add_topic(op[1], op[2], op[3], serialization_format=op[4], type_description_hash=op[5])
                    appenders.append(writer.appender(op[1], locked=False))
                    answer = len(appenders) - 1
                elif code == _SYNC:
                    answer = None
                else:
                    assert writer is not None
                    try:
                        writer.close()
                        _send(out, None)
                    except WriterError as err:
                        _send(out, err)
                    return
            except WriterError as err:
                answer = err
            _send(out, answer)


if __name__ == '__main__':
    _serve(sys.stdin.buffer, sys.stdout.buffer)
