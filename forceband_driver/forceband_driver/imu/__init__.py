"""The wrist IMU: accel + gyro from the ForceBand microcontroller, orientation fused on the host."""
