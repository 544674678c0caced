"""Data sources of the driver and sensor nodes: the seam between their topic side and their device side.

force_sensor, slope_sensor and wheel_drives publish and check on the topic side;
where their data comes from is a *source* object handed to the node:

- :class:`ForceSource` ``read() -> ForceSample | None``: the handle force sensor.
- :class:`ImuSource` ``read() -> ImuSample | None``: the slope sensor (accelerometer, gyro).
- :class:`WheelDrive` ``read() -> WheelSample | None`` and ``command(tau_r, tau_l, hold)``:
  the two wheel drives.

``read()`` returns the newest sample the device produced since the previous
call, or None when nothing new came (the node then counts the silence against
its timeout). A sample's ``stamp`` [s] is the time of measurement on the
node's clock base (simulated time when the graph runs on it) if the device
knows it, else None and the node stamps the sample when it reads it. Values
are as measured, unchecked: the node checks them (finite, in range) before
anything reaches a topic.

The sources are the mock hardware's simulated devices (``MockHardware.force_source()``
etc., parameter ``interface: devices``) or those that decode bus frames
(:mod:`walkassist_ros.nodes.dbc_sources`); the topic side is the same for both.
No rclpy here.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from walkassist_ros.sim.devices import ForceSample, ImuSample, WheelSample

__all__ = ['ForceSource', 'ImuSource', 'WheelDrive']


@runtime_checkable
class ForceSource(Protocol):
    """Where force_sensor reads the handle force."""

    def read(self) -> ForceSample | None:
        """The newest reading since the previous call, or None."""
        ...


@runtime_checkable
class ImuSource(Protocol):
    """Where slope_sensor reads the accelerometer (and gyro)."""

    def read(self) -> ImuSample | None:
        """The newest reading since the previous call, or None."""
        ...


@runtime_checkable
class WheelDrive(Protocol):
    """The two wheel drives as wheel_drives sees them."""

    def read(self) -> WheelSample | None:
        """The newest feedback since the previous call, or None."""
        ...

    def command(self, tau_r: float, tau_l: float, hold: bool) -> None:
        """Apply torques [N m] (already checked and limited); ``hold`` asks for the holding brake.

        The holding brake engages once the wheels stand; a drive keeps applying the
        last command until the next one (its own watchdog aside).
        """
        ...
