"""What the walker's devices emit: a handle-force reading, a slope-sensor reading, the wheel drives' feedback."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ['STREAMS', 'WHEELS', 'ForceSample', 'ImuSample', 'Sample', 'WheelSample']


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
