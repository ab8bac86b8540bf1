recorder:
  ros__parameters:
    output_dir: forceband_bags        # relative to the working directory
    bag_name: ""                      # empty: <user>_<kind>_<UTC date-time>
    storage: mcap                     # mcap | sqlite3
    topics: ["/forceband/emg", "/forceband/imu", "/forceband/fingertip_force", "/camera/image/compressed"]
    extra_topics: [""]                # more topics of any type, e.g. ["/forceband/finger_forces"]
    flush_period_s: 1.0               # a SIGKILL or power loss costs at most this much data
    fsync: false                      # true: every flush also reaches the disk (power-loss safe)
    report_period_s: 2.0
    duration_s: 0.0                   # 0: until Ctrl-C / SIGTERM
    user_id: user00
    electrode_layout: anatomical      # anatomical | even
    session_kind: demonstration       # calibration | demonstration | pretrain
    action: ""
    gesture: ""
    object_name: ""
    object_weight_kg: 0.0
    notes: ""
