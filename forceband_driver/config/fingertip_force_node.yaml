# fingertip_force_node: five fingertip FSRs on the ForceBand FSR board (12-bit ADC, 250 Hz).
fingertip_force_node:
  ros__parameters:
    port: /dev/ttyACM1
    baudrate: 115200
    calibration_file: ""        # "" = config/fsr_calibration.yaml of this package
    block_size: 10              # samples per FingerForces message
    autostart: true
    retry_s: 1.0
    stall_timeout_s: 2.0
