"""Test set-up: ROS 2 stays on loopback, each test run in a DDS domain of its own."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
os.environ.setdefault('MPLBACKEND', 'Agg')
# the nodes' state files (mpc_controller's pose_file 'auto') go to a folder of this run, never ~/.ros
os.environ['ROS_HOME'] = tempfile.mkdtemp(prefix='walkassist-test-ros-home-')

# the shared test helpers (bag_samples, replay_session, mock_rig, process_rig, and to_sqlite of
# test_convert) import by name from any test folder, whichever folders pytest collects first
_HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(_HERE / folder) for folder in ('bag', 'nodes', 'session') if str(_HERE / folder) not in sys.path]
