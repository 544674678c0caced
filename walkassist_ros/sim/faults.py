"""Fault injection models of the simulated walker's sensor streams: pure Python, seeded, testable.

The mock hardware node applies these to what it emits (messages on the topic
interface, device samples on the in-process device interface). Each fault acts
in a time window of simulated time ``[start, start + duration)`` [s]; the
default window never opens, so a default-built fault does nothing.

- :class:`Dropout`: the stream falls silent (nothing is emitted).
- :class:`NaNValues`: the stream's values are replaced by NaN (the stamp stays).
- :class:`StuckEncoder`: a wheel encoder stops counting: its angle stays at the
  value of the onset and its speed reads zero.
- :class:`DelayLine`: items are held back by ``delay`` [s]; with
  ``reorder_probability`` an item is also swapped with its successor (it comes out
  right after the next item), seeded, so that the order of a run is reproducible.
- :class:`StreamFaults`: dropout, NaN and delay of one stream, applied in that order.

No rclpy here: the objects take and return plain values, so they are unit-tested
without ROS (test/sim/test_faults.py).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from walkassist_ros.control.errors import ParameterError

__all__ = ['DelayLine', 'Dropout', 'NaNValues', 'StreamFaults', 'StuckEncoder', 'Window']

T = TypeVar('T')
#: Tolerance [s] of the window boundaries, so that sample times k / rate fall on the side they mean.
_EPS = 1e-9


def _check_time(name: str, value: float, *, allow_inf: bool) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value)
    if ok and not allow_inf:
        ok = math.isfinite(value)
    if not ok:
        msg = f'{name} must be a number of seconds, got {value!r}'
        raise ParameterError(msg)


@dataclass(frozen=True, slots=True)
class Window:
    """A time window ``[start, start + duration)`` of simulated time [s]; by default it never opens."""

    start: float = math.inf
    duration: float = math.inf

    def __post_init__(self) -> None:
        """Validate: start a number (inf: never), duration >= 0 (inf: for ever)."""
        _check_time('fault start', self.start, allow_inf=True)
        _check_time('fault duration', self.duration, allow_inf=True)
        if self.duration < 0:
            msg = f'fault duration must be >= 0 s, got {self.duration!r}'
            raise ParameterError(msg)

    @property
    def end(self) -> float:
        """End of the window [s] (exclusive)."""
        return self.start + self.duration

    def active(self, t: float) -> bool:
        """Whether the window is open at time t [s] (a time within 1 ns of a boundary counts as on it)."""
        start = self.start
        return start - _EPS <= t < start + self.duration - _EPS  # end - _EPS, without the property


@dataclass(frozen=True, slots=True)
class Dropout:
    """Sensor dropout: nothing is emitted while the window is open."""

    window: Window = field(default_factory=Window)

    def drops(self, t: float) -> bool:
        """Whether an item produced at time t [s] is lost."""
        return self.window.active(t)


@dataclass(frozen=True, slots=True)
class NaNValues:
    """NaN values: while the window is open every value of an item reads NaN."""

    window: Window = field(default_factory=Window)

    def corrupts(self, t: float) -> bool:
        """Whether an item produced at time t [s] has its values replaced by NaN."""
        return self.window.active(t)

    def apply(self, t: float, values: Sequence[float]) -> tuple[float, ...]:
        """The values as emitted at time t [s]: NaN in the window, unchanged outside."""
        if self.corrupts(t):
            return tuple(math.nan for _ in values)
        return tuple(values)


@dataclass(slots=True)
class StuckEncoder:
    """A wheel encoder that stops counting in the window: angle [rad] frozen at the onset, speed 0 rad/s.

    Stateful (it latches the angle at the onset); one object per wheel.
    """

    window: Window = field(default_factory=Window)
    _latched: float | None = field(default=None, repr=False)

    def apply(self, t: float, position: float, velocity: float) -> tuple[float, float]:
        """The emitted (angle [rad], speed [rad/s]) at time t [s] for the encoder's true reading."""
        if not self.window.active(t):
            self._latched = None
            return position, velocity
        if self._latched is None:
            self._latched = position
        return self._latched, 0.0


class DelayLine(Generic[T]):
    """Delayed and reordered delivery of a stream of items.

    ``push(t, item)`` hands in an item produced at time t [s]; ``pop(t)`` returns,
    in delivery order, the items due by time t [s]. An item pushed while the
    window is open is due ``delay`` [s] later, else at once, but never before an
    item pushed earlier (first in, first out). While the window is open each
    item is, with ``reorder_probability``, held back and delivered right after
    the next item pushed (the two swap places); the draws come from a generator
    seeded with ``seed``, so the same pushes give the same order.
    """

    def __init__(self, delay: float = 0.0, reorder_probability: float = 0.0, *, seed: int = 0,
                 window: Window | None = None) -> None:
        """Validate: ``delay`` >= 0 s and finite, ``reorder_probability`` in [0, 1]."""
        if not (isinstance(delay, (int, float)) and math.isfinite(delay) and delay >= 0.0):
            msg = f'delay must be a finite number of seconds >= 0, got {delay!r}'
            raise ParameterError(msg)
        if not (isinstance(reorder_probability, (int, float)) and 0.0 <= reorder_probability <= 1.0):
            msg = f'reorder_probability must lie in [0, 1], got {reorder_probability!r}'
            raise ParameterError(msg)
        self.delay = float(delay)
        self.reorder_probability = float(reorder_probability)
        self.window = window if window is not None else Window()
        self._rng = np.random.default_rng(seed)
        self._queue: deque[tuple[float, T]] = deque()
        self._held: T | None = None
        self._has_held = False
        self._last_due = -math.inf

    @property
    def pending(self) -> int:
        """Number of items handed in and not yet delivered."""
        return len(self._queue) + (1 if self._has_held else 0)

    def push(self, t: float, item: T) -> None:
        """Hand in ``item`` produced at time t [s]."""
        active = self.window.active(t)
        due = max(t + (self.delay if active else 0.0), self._last_due)
        self._last_due = due
        self._queue.append((due, item))
        if self._has_held:
            # the held item comes out right after this one: the two have swapped places
            self._queue.append((due, self._held))  # type: ignore[arg-type]
            self._held, self._has_held = None, False
        elif active and self.reorder_probability > 0.0 and self._rng.random() < self.reorder_probability:
            self._held = self._queue.pop()[1]
            self._has_held = True

    def pop(self, t: float) -> list[T]:
        """The items due by time t [s], in delivery order (removed from the line)."""
        out: list[T] = []
        while self._queue and self._queue[0][0] <= t + 1e-12:
            out.append(self._queue.popleft()[1])
        return out

    def passthrough(self, t: float) -> bool:
        """Whether an item pushed at t [s] would come out at once, unchanged and in place.

        Nothing pending, the window shut, and no earlier item due after t (the order's bound).
        """
        return not self._queue and not self._has_held and self._last_due <= t + 1e-12 and not self.window.active(t)

    def pass_item(self, t: float) -> None:
        """:meth:`push` then :meth:`pop` at t [s] of an item that passes through: only the order's bound moves on."""
        self._last_due = max(t, self._last_due)


class StreamFaults(Generic[T]):
    """The faults of one sensor stream, applied in order: dropout, NaN values, delay and reordering.

    ``emit(t, item, nanify)`` hands in the item produced at time t [s] and returns
    what leaves the stream at t: nothing while it drops out, ``nanify(item)`` while
    its values read NaN, and whatever the delay line delivers by t.
    """

    def __init__(self, dropout: Dropout | None = None, nan: NaNValues | None = None,
                 delay: DelayLine[T] | None = None) -> None:
        """Each fault defaults to one that never acts."""
        self.dropout = dropout or Dropout()
        self.nan = nan or NaNValues()
        self.delay: DelayLine[T] = delay if delay is not None else DelayLine()

    def active(self, t: float) -> list[str]:
        """Names of the faults acting at time t [s] (dropout, nan, delay)."""
        names = []
        if self.dropout.drops(t):
            names.append('dropout')
        if self.nan.corrupts(t):
            names.append('nan')
        if self.delay.window.active(t):
            names.append('delay')
        return names

    def emit(self, t: float, item: T, nanify: Callable[[T], T]) -> list[T]:
        """What the stream delivers at time t [s] when ``item`` is produced then."""
        delay = self.delay
        if delay.passthrough(t) and not (self.dropout.drops(t) or self.nan.corrupts(t)):
            delay.pass_item(t)  # out at once and unchanged: what push and pop would do
            return [item]
        if not self.dropout.drops(t):
            self.delay.push(t, nanify(item) if self.nan.corrupts(t) else item)
        return self.delay.pop(t)
