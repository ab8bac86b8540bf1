"""Cyton sEMG, IMU and fingertip-force drivers, their emulators and the synthetic subject that drives them."""
