"""walkassist_ros: active and passive guidance of a walk-assist robot on a slope."""

__version__ = '0.1.0'
