"""ROS 2 nodes of the walker: thin rclpy shells over ``walkassist_ros.control`` and ``walkassist_ros.sim``.

One module per node, each with a ``main()`` console entry point (see setup.py):
wheel_drives, force_sensor, slope_sensor, planner, mpc_controller, mock_hardware,
bringup. ``topics`` defines the topic contract, ``common`` the shared plumbing,
``graph`` an in-process runner of the whole graph on simulated time.
Importing this package does not import rclpy; its modules do.
"""
