"""EMG2Force: per-finger force from wrist sEMG and IMU; training, calibration, evaluation, live estimation, bag labeling."""
