"""The user's push on the handles, Section VII: F(t) = F0 (1 + k sin(pi t / 2)) N."""

from __future__ import annotations

import math
from dataclasses import dataclass

from walkassist_ros.control.errors import ParameterError

__all__ = ['UserForce']


@dataclass(frozen=True, slots=True)
class UserForce:
    """F(t) = mean (1 + ripple sin(2 pi t / period)) [N]; the paper's is 10 (1 + 0.1 sin(pi t / 2)).

    ``release_after`` [s] (optional) makes the user let go of the handles then (F = 0).
    """

    mean: float = 10.0
    ripple: float = 0.1
    period: float = 4.0
    release_after: float = math.inf

    def __post_init__(self) -> None:
        """Validate."""
        for name in ('mean', 'ripple', 'period'):
            value = getattr(self, name)
            if not math.isfinite(value):
                msg = f'user force {name} must be finite, got {value!r}'
                raise ParameterError(msg)
        if self.period <= 0:
            msg = f'user force period must be positive, got {self.period!r} s'
            raise ParameterError(msg)

    def __call__(self, t: float) -> float:
        """The force [N] along the walker's heading at time t [s]."""
        if t >= self.release_after:
            return 0.0
        return self.mean * (1.0 + self.ripple * math.sin(2.0 * math.pi * t / self.period))
