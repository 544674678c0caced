"""What the DBC driver keeps of every frame stream it watches and of every wheel, between frames."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from walkassist_ros.can.protocol import FrameSpec

__all__ = ['Stream', 'Wheel']


@dataclass
class Stream:
    """One watched frame of a device: its role (feedback, heartbeat, data), timeout [s], last receive [s], values."""

    spec: FrameSpec
    device: str
    role: str
    timeout: float
    last_rx: float | None = None
    values: dict[str, float] | None = None


@dataclass
class Wheel:
    """A wheel's feedback so far: unwrapped counts, last raw counts, velocity [rad/s], status bits, drive state."""

    counts: int = 0
    raw: int | None = None
    velocity: float = math.nan
    status: dict[str, int] = field(default_factory=dict)
    state: str | None = None
    #: Counter of the last accepted feedback frame.
    counter: int | None = None
    #: The last refused (implausible) frame: raw counts, velocity, receive time, counter; and how many agree.
    suspect: tuple[int, float, float, int | None] | None = None
    suspects: int = 0
