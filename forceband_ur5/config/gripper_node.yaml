gripper_node:
  ros__parameters:
    transport: urcap            # urcap (URCap socket on the UR controller) or modbus (RS-485/USB adapter)
    host: 127.0.0.1             # the UR controller's address (127.0.0.1: `forceband emulate-gripper`)
    port: 63352                 # Robotiq URCap server port
    serial_port: /dev/ttyUSB0   # modbus only
    modbus_slave_id: 9          # Robotiq default
    poll_rate_hz: 50.0
    timeout_s: 0.5
    reconnect_period_s: 1.0
    open_count: 0               # calibration: position count at the open end and its measured aperture
    open_mm: 85.0
    closed_count: 255           # ... and at the closed end
    closed_mm: 0.0
