# diagnostic_aggregator's analyzers for the walker (ROS 2 Jazzy, GenericAnalyzer):
#   ros2 run diagnostic_aggregator aggregator_node --ros-args --params-file \
#     install/walkassist_ros/share/walkassist_ros/config/diagnostic_analyzers.yaml
# Every node publishes its statuses '<node>: <what>' on /diagnostics once a second and on change
# (nodes/common.py Diagnostics, as diagnostic_updater does); a status not heard of for `timeout`
# seconds is marked stale. /diagnostics_agg then shows them under Walker/<path>, e.g. in rqt_robot_monitor.
analyzers:
  ros__parameters:
    path: Walker
    drives:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Wheel drives
      find_and_remove_prefix: ['wheel_drives: ']
      timeout: 5.0
    force_sensor:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Force sensor
      find_and_remove_prefix: ['force_sensor: ']
      timeout: 5.0
    slope_sensor:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Slope sensor
      find_and_remove_prefix: ['slope_sensor: ']
      timeout: 5.0
    planner:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Planner
      find_and_remove_prefix: ['planner: ']
      timeout: 5.0
    controller:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Controller
      find_and_remove_prefix: ['mpc_controller: ']
      timeout: 5.0
    mock_hardware:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Simulated walker
      find_and_remove_prefix: ['mock_hardware: ']
      timeout: 5.0
    recorder:
      type: diagnostic_aggregator/GenericAnalyzer
      path: Recorder
      find_and_remove_prefix: ['recorder: ']
      timeout: 5.0
