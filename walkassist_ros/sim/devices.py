"""What the walker's devices emit: a handle-force reading, a slope-sensor reading, the wheel drives' feedback.

:class:`Slot` and :class:`SlotDrive` serve them in process (the mock's ``interface: devices``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ['STREAMS', 'WHEELS', 'ForceSample', 'ImuSample', 'Sample', 'Slot', 'SlotDrive', 'WheelSample']


@dataclass(frozen=True, slots=True)
class ForceSample:
    """A handle-force reading: ``force`` [N] along the walker's heading (push positive)."""

    stamp: float | None
    force: float


@dataclass(frozen=True, slots=True)
class ImuSample:
    """A slope-sensor reading in body axes (x forward, y left, z up).

    ``accel`` (fx, fy, fz) [m/s^2] is the specific force; ``gyro`` (wx, wy, wz)
    [rad/s] the angular velocity, or None for an accelerometer-only device.
    """

    stamp: float | None
    accel: tuple[float, float, float]
    gyro: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class WheelSample:
    """Wheel-drive feedback, (right, left): ``position`` [rad], ``velocity`` [rad/s], ``effort`` [N m] applied."""

    stamp: float | None
    position: tuple[float, float]
    velocity: tuple[float, float]
    effort: tuple[float, float]


#: A reading of any of the three devices.
Sample = ForceSample | ImuSample | WheelSample
#: The devices' streams, named as their topics (nodes/topics.py): force, slope sensor, wheel drives.
STREAMS: tuple[str, ...] = ('user_force', 'imu', 'wheel_states')
#: The wheels, right then left, named as their joints in wheel_states.
WHEELS: tuple[str, str] = ('wheel_right', 'wheel_left')


class Slot:
    """The newest sample of a device, taken by its reader (thread-safe): a ForceSource or an ImuSource."""

    def __init__(self, lock: threading.Lock) -> None:
        """``lock``: shared by the slots of one walker."""
        self._lock = lock
        self._item: Any = None

    def put(self, item: Any) -> None:
        """The device emits ``item`` (a sample), replacing one not taken yet."""
        with self._lock:
            self._item = item

    def read(self) -> Any:
        """The newest sample since the previous call, or None."""
        with self._lock:
            item, self._item = self._item, None
        return item


class SlotDrive:
    """The wheel drives as a :class:`~walkassist_ros.nodes.sources.WheelDrive`: feedback from a slot, commands on."""

    def __init__(self, slot: Slot, apply: Callable[[float, float, bool], None]) -> None:
        """``slot``: the drives' feedback; ``apply(tau_r, tau_l, hold)``: a command [N m] to the walker."""
        self._slot = slot
        self._apply = apply

    def read(self) -> WheelSample | None:
        """The newest feedback since the previous call, or None."""
        return self._slot.read()

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        """Torques [N m] and the holding-brake request, applied from the current tick on."""
        self._apply(tau_r, tau_l, hold)
