"""ament_python set-up of walkassist_ros: `colcon build` on a robot PC, `pip install -e .` in a venv."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'walkassist_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/urdf', glob('urdf/*.urdf')),
        ('share/' + package_name + '/rviz', glob('rviz/*.rviz')),
        ('share/' + package_name + '/foxglove', glob('foxglove/*.json')),
        ('share/doc/' + package_name, ['LICENSE', 'CHANGELOG.rst', 'README.md']),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'PyYAML', 'python-can>=4.3', 'cantools>=39', 'mcap>=1.1',
                      'canopen>=2.4'],
    python_requires='>=3.11',
    zip_safe=True,
    maintainer='walkassist_ros developers',
    maintainer_email='walkassist@example.org',
    description='Active and passive guidance of a walk-assist robot on a slope, with ROS 2 nodes.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'walkassist = walkassist_ros.cli:main',
            # ROS 2 node executables (installed under lib/walkassist_ros for `ros2 run`)
            'wheel_drives = walkassist_ros.nodes.wheel_drives:main',
            # deprecated alias of wheel_drives for one release (runs the node under its old name can_driver)
            'can_driver = walkassist_ros.nodes.wheel_drives:deprecated_main',
            'force_sensor = walkassist_ros.nodes.force_sensor:main',
            'slope_sensor = walkassist_ros.nodes.slope_sensor:main',
            'planner = walkassist_ros.nodes.planner:main',
            'mpc_controller = walkassist_ros.nodes.mpc_controller:main',
            'mock_hardware = walkassist_ros.nodes.mock_hardware:main',
            'bringup = walkassist_ros.nodes.bringup:main',
            'recorder = walkassist_ros.nodes.recorder:main',
        ],
    },
)
