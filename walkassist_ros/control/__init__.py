"""The method of the paper as a library without rclpy: parameters, terrain, path, flatness, trajectories, gains, MPC."""
