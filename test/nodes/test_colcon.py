"""`colcon build` of the package works and puts every node executable where `ros2 run` looks.

Needs colcon in the same virtual environment as rclpy (requirements.txt lists colcon-core,
colcon-ros, colcon-python-setup-py, ros-ament-package, colcon-bash); skipped otherwise.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NODES = ('wheel_drives', 'force_sensor', 'slope_sensor', 'planner', 'mpc_controller', 'mock_hardware', 'bringup',
         'recorder', 'can_driver')  # can_driver: wheel_drives' deprecated alias, for one release


def _colcon() -> Path:
    try:
        import colcon_core  # noqa: F401
        import colcon_ros  # noqa: F401
    except ImportError as err:
        pytest.skip(f'colcon is not importable in this environment ({err}); '
                    'pip install colcon-core colcon-ros colcon-python-setup-py ros-ament-package colcon-bash')
    exe = Path(sys.executable).parent / 'colcon'
    if not exe.is_file():
        pytest.skip(f'colcon is importable but has no executable beside {sys.executable}')
    return exe


def test_colcon_build_installs_the_node_executables(tmp_path: Path) -> None:
    colcon = _colcon()
    src = tmp_path / 'src' / 'walkassist_ros'
    src.mkdir(parents=True)
    ignore = shutil.ignore_patterns('__pycache__', '*.pyc', '*.egg-info', '.pytest_cache')
    for name in ('package.xml', 'setup.py', 'setup.cfg', 'LICENSE', 'CHANGELOG.rst', 'README.md'):
        shutil.copy2(ROOT / name, src / name)
    for name in ('resource', 'walkassist_ros', 'config', 'launch', 'urdf', 'rviz', 'foxglove'):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    env = {k: v for k, v in os.environ.items() if not k.startswith(('AMENT_', 'COLCON_'))}
    env['PATH'] = f'{Path(sys.executable).parent}{os.pathsep}{env.get("PATH", "")}'
    proc = subprocess.run(
        [str(colcon), '--log-base', str(tmp_path / 'log'), 'build', '--base-paths', str(tmp_path / 'src'),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install'),
         '--event-handlers', 'console_direct-'],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    lib = tmp_path / 'install' / 'walkassist_ros' / 'lib' / 'walkassist_ros'
    for node in NODES:
        exe = lib / node
        assert exe.is_file(), f'{exe} missing; have {sorted(p.name for p in lib.iterdir())}'
        assert os.access(exe, os.X_OK)
        first = exe.read_text(encoding='utf-8').splitlines()[0]
        assert first.startswith('#!') and 'python' in first, first
    share = tmp_path / 'install' / 'walkassist_ros' / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'walkassist_ros').is_file()
    assert (share / 'walkassist_ros' / 'config' / 'walkassist.yaml').is_file()
    assert (share / 'walkassist_ros' / 'package.xml').is_file()
    # what `ros2 launch walkassist_ros walker.launch.py` and the viewers read from share/
    for rel in ('launch/walker.launch.py', 'launch/mock.launch.py', 'urdf/walker.urdf', 'rviz/walker.rviz',
                'foxglove/walker.json', 'config/diagnostic_analyzers.yaml'):
        installed = share / 'walkassist_ros' / rel
        assert installed.is_file(), f'{rel} not installed'
        assert installed.read_bytes() == (ROOT / rel).read_bytes()
    assert (share / 'doc' / 'walkassist_ros' / 'LICENSE').is_file()
    # the installed executable runs (argument parsing happens before rclpy.init), with the
    # install's site-packages first on the path as install/setup.bash puts it
    site = next((tmp_path / 'install' / 'walkassist_ros' / 'lib').glob('python3*/site-packages'))
    env['PYTHONPATH'] = f'{site}{os.pathsep}{env.get("PYTHONPATH", "")}'
    run = subprocess.run([str(lib / 'bringup'), '--help'], env=env, capture_output=True, text=True, timeout=60,
                         check=False)
    assert run.returncode == 0 and 'usage' in run.stdout, run.stdout + run.stderr
