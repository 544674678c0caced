# A simulated walker that is not the controller's model (issue 14): 1.3 x the model's 30 kg, a bag
# or a user leaning on it. mock_hardware's parameters (docs/nodes.md): plant.robot.* (0: the
# controller's robot.*), plant.terrain.* (kind '': the controller's map), user.*.
#   walkassist sim --plant-params config/plant_heavy.yaml
#   ros2 run walkassist_ros mock_hardware --ros-args --params-file config/walkassist.yaml \
#       --params-file config/plant_heavy.yaml
/**:
  ros__parameters:
    plant:
      robot:
        mass: 39.0          # kg (the model: robot.mass 30.0)
    user:
      mean: 10.0            # N, the push F0 of F = F0 (1 + ripple sin(2 pi t / period))
