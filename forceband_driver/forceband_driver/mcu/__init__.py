"""The small framed serial protocol of the ForceBand microcontrollers (IMU and fingertip FSRs)."""
