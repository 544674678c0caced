"""ROS 2 nodes of the walker: thin rclpy shells over ``walkassist_ros.control`` and ``walkassist_ros.sim``.

One module per node, each with a ``main()`` console entry point (see setup.py):
wheel_drives, force_sensor, slope_sensor, planner, mpc_controller, mock_hardware,
bringup. ``topics`` defines the topic contract; ``params``, ``diagnostics``, ``checks``
and ``spin`` the shared plumbing; ``bus_params``, ``bus_link`` and ``bus_attachment`` the
CAN bus side that the nodes with ``source: can`` share (docs/nodes.md, "CAN nodes").
Importing this package does not import rclpy; its modules do.
"""
