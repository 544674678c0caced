"""Test set-up: ROS 2 stays on loopback, each test run in a DDS domain of its own."""

from __future__ import annotations

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
os.environ.setdefault('MPLBACKEND', 'Agg')
