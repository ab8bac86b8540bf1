arm_node:
  ros__parameters:
    backend: sim                # rtde (a real UR5 through ur_rtde) or sim (kinematic UR5)
    robot_ip: 192.168.1.102     # rtde only: the UR controller
    rate_hz: 125.0              # servoL streaming rate (CB3: 125 Hz, e-Series: up to 500 Hz)
    lookahead_time_s: 0.1       # servoL lookahead, 0.03..0.2 s
    servo_gain: 300.0           # servoL gain, 100..2000
    workspace_min_m: [0.25, -0.40, 0.02]   # workspace box in the base frame; targets are clipped into it
    workspace_max_m: [0.75, 0.50, 0.45]
    max_speed_m_s: 0.5          # TCP speed limit of the streamed set-points
    max_accel_m_s2: 2.5         # TCP acceleration limit
    watchdog_s: 0.1             # stop the arm when no target arrived for this long
