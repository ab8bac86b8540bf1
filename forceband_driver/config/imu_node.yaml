# imu_node: the ForceBand IMU board (accel + gyro, 250 Hz); orientation fused on the host.
imu_node:
  ros__parameters:
    port: /dev/ttyACM0
    baudrate: 115200
    frame_id: forceband_imu
    autostart: true
    retry_s: 1.0
    stall_timeout_s: 2.0
