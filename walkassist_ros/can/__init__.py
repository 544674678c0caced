"""The walker's CAN layer: the DBC protocol, the bus driver, bus opening, the device emulator, bus load.

A pure library (python-can and cantools, no rclpy): the wheel_drives,
force_sensor, slope_sensor and mock_hardware nodes are written against it.
See docs/can.md.
"""

from walkassist_ros.can.bus import (
    BusParams,
    RemoteServerProcess,
    RemoteServerThread,
    open_bus,
    remote_available,
)
from walkassist_ros.can.driver import WalkerBus
from walkassist_ros.can.driver_config import DriverConfig
from walkassist_ros.can.emulator import (
    AppliedTorques,
    Command,
    EmulatorFaults,
    WalkerEmulator,
)
from walkassist_ros.can.error_frames import classify_error_frame, error_frame
from walkassist_ros.can.errors import (
    CanLayerError,
    CanLayerInitializationError,
    CanLayerOperationError,
    CanLayerTimeoutError,
    ChecksumError,
    CounterError,
    DatabaseError,
    DeviceTimeoutError,
    EncodeError,
    FrameError,
    FrameFormatError,
    FrameLengthError,
    SendError,
    SignalRangeError,
    UnknownFrameError,
)
from walkassist_ros.can.faults import BUS, Fault, Level
from walkassist_ros.can.load import bus_load, frame_bits
from walkassist_ros.can.protocol import (
    DEFAULT_DBC,
    DEVICES,
    DRIVE_LEFT,
    DRIVE_RIGHT,
    DRIVES,
    FORCE,
    SLOPE,
    CounterCheck,
    Decoded,
    DriveLayout,
    ForceLayout,
    FrameSpec,
    Layout,
    Protocol,
    RollingCounter,
    SlopeLayout,
)
from walkassist_ros.can.readings import ForceReading, SlopeReading, WheelFeedback, WheelReading

__all__ = [
    'BUS', 'DEFAULT_DBC', 'DEVICES', 'DRIVES', 'DRIVE_LEFT', 'DRIVE_RIGHT', 'FORCE', 'SLOPE',
    'AppliedTorques', 'BusParams', 'CanLayerError', 'CanLayerInitializationError', 'CanLayerOperationError',
    'CanLayerTimeoutError', 'ChecksumError', 'Command', 'CounterCheck', 'CounterError', 'DatabaseError', 'Decoded',
    'DeviceTimeoutError', 'DriveLayout', 'DriverConfig', 'EmulatorFaults', 'EncodeError', 'Fault', 'ForceLayout',
    'ForceReading', 'FrameError', 'FrameFormatError', 'FrameLengthError', 'FrameSpec', 'Layout', 'Level', 'Protocol',
    'RemoteServerProcess', 'RemoteServerThread', 'RollingCounter', 'SendError', 'SignalRangeError', 'SlopeLayout',
    'SlopeReading', 'UnknownFrameError', 'WalkerBus', 'WalkerEmulator', 'WheelFeedback', 'WheelReading',
    'bus_load', 'classify_error_frame', 'error_frame', 'frame_bits', 'open_bus', 'remote_available',
]
