"""Test set-up: ROS 2 stays on loopback, each test run in a DDS domain of its own."""

from __future__ import annotations

import os
import tempfile

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
os.environ.setdefault('MPLBACKEND', 'Agg')
# the nodes' state files (mpc_controller's pose_file 'auto') go to a folder of this run, never ~/.ros
os.environ['ROS_HOME'] = tempfile.mkdtemp(prefix='walkassist-test-ros-home-')
