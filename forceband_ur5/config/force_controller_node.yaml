force_controller_node:
  ros__parameters:
    rate_hz: 100.0                  # >= 100 Hz
    pregrasp_force_n: 5.0                     # paper appendix E: 5 N pre-grasp
    contact_threshold_n: 0.5
    approach_speed_mm_s: 20.0
    settle_band_n: 0.75                       # one position count is ~1 N on a rigid object
    settle_time_s: 0.15
    pregrasp_max_rate_mm_s: 15.0
    bandwidth_rad_s: 5.0                      # force-loop bandwidth; kp = bandwidth / stiffness
    derivative_time_s: 0.02
    force_filter_time_s: 0.01
    max_aperture_rate_mm_s: 40.0              # PD output limit
    max_force_n: 25.0                         # hard maximum grip force
    force_margin_n: 2.0
    stale_after_s: 0.1                       # open safely when the fingertip force is older than this
    max_lead_mm: 3.0                          # anti-windup: max command lead over the jaws
    initial_stiffness_n_per_mm: 1.0
    min_stiffness_n_per_mm: 0.05
    servo_stiffness_n_per_mm: 4.0
