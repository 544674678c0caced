# Parameters of the walker and its guidance, SI units (REP 103).
# Defaults are the values of the paper's Section VII; the choices the paper
# leaves open are marked "ours" (walkassist_ros/control/params.py says why).
# ROS 2 parameter-file layout: `ros2 run walkassist_ros <node> --ros-args
# --params-file config/walkassist.yaml`, and `walkassist sim --params` reads it too.
/**:
  ros__parameters:
    mode: active            # active (brakes + gravity compensation) or passive (brakes only)
    robot:
      mass: 30.0            # kg
      inertia_11: 2.61      # kg m^2
      inertia_22: 2.61      # kg m^2
      inertia_33: 5.22      # kg m^2
      inertia_13: 1.74      # kg m^2
      wheel_radius: 0.0605  # m
      half_track: 0.295     # m, half the distance between the wheels (b)
      gravity: 9.81         # m/s^2
    guidance:
      period: 0.25          # s, MPC period dt
      v_bar: 0.3            # m/s
      omega_bar: 0.3        # rad/s
      force_tol: 0.1        # N
      v_tol: 0.03           # m/s
      p_min: 0.1
      p_max: 0.3
      beta: 0.95
      rho_d: 0.98
      rho_i: 1.02
      gamma: 1.0            # s, eq. (26) time constant (ours)
      max_iterations: 200   # bound on n in the gain loops (ours)
      turn_radius: 2.0      # m, tangent-circle radius c (ours)
      max_arc_angle: 1.5707963267948966  # rad, theta_m = pi/2 (ours)
      index_evaluation: period  # start | period | plan (ours)
      waypoint_tolerance: 0.01  # m (ours)
      standstill_speed: 0.005   # m/s, below it the holding brake may engage (ours)
      release_gain: 0.12        # N m s/rad, braking when released / at the goal (ours)
      hold_gain: 2.0            # N m s/rad, holding brake while it engages (ours)
      torque_limit: 10.0        # N m per wheel (ours)
    progress:               # the progress monitor (ours; docs/nodes.md, "Progress monitor")
      min_advance: 0.05     # m, the distance to go must fall by this much to count as progress
      stall_warn: 2.0       # s of pushed time without progress: WARN
      stall_error: 4.0      # s: ERROR (the guidance stops and holds)
      regress_warn: 0.25    # m above the least distance to go: WARN (moving away)
      regress_error: 0.5    # m: ERROR
      off_path_warn: 0.5    # m cross-track: WARN, re-plan from the current pose
      off_path_error: 1.5   # m: ERROR
      max_replans: 2        # re-plans per route
      max_restarts: 3       # falls from GUIDE to START within restart_window beyond which it warns
      restart_window: 20.0  # s of pushed time
      arrival_slip: 30.0    # s, a planned arrival this much later than the earliest is late ...
      arrival_time: 8.0     # s ... and warns when late this long
      on_error: stop        # stop (brake, hold until a new route or pose) | report
    terrain:
      kind: sigmoid         # sigmoid | flat | table (with file: surveyed.csv)
      height: 0.3           # m
      steepness: 2.0        # 1/m
      center: 3.0           # m
