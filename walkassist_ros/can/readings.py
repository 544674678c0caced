"""What the drive backends and the sensors deliver: the latest checked value of a device with its receive time."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

__all__ = ['ForceReading', 'Reading', 'SlopeReading', 'WheelFeedback', 'WheelReading']


@dataclass(frozen=True, slots=True)
class WheelReading:
    """One wheel's latest feedback: position [rad] (unwrapped), velocity [rad/s], raw counts; status bits."""

    position: float
    velocity: float
    counts: int
    #: Receive time on the driver's clock [s]; NaN if none yet.
    stamp: float
    valid: bool
    #: Why the reading is invalid ('' when valid).
    reason: str
    status: Mapping[str, int] = field(default_factory=dict)
    #: The drive's heartbeat state (VAL_ name; CiA 402: the state machine's state), None before its first heartbeat.
    state: str | None = None
    #: The torque [N m] the drive reports it applies (CiA 402: 0x6077), NaN where the drive does not report it.
    torque: float = math.nan


@dataclass(frozen=True, slots=True)
class WheelFeedback:
    """Both wheels."""

    right: WheelReading
    left: WheelReading

    @property
    def valid(self) -> bool:
        """Both wheels valid."""
        return self.right.valid and self.left.valid


@dataclass(frozen=True, slots=True)
class ForceReading:
    """The handle force [N] along the heading, positive forward."""

    force: float
    stamp: float
    valid: bool
    reason: str


@dataclass(frozen=True, slots=True)
class SlopeReading:
    """The slope sensor's specific force [m/s^2] in body axes."""

    ax: float
    ay: float
    az: float
    stamp: float
    valid: bool
    reason: str


Reading = WheelReading | ForceReading | SlopeReading
