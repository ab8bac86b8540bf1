"""Host-side orientation for a 6-axis IMU with imufusion (the x-io Fusion AHRS), without ROS, so
the live driver and the dataset simulation compute orientation the same way."""
import imufusion
import numpy as np

FUSION_GAIN = 0.5
GYRO_RANGE_DPS = 1000.0
ACCEL_REJECTION_DEG = 10.0
REJECTION_TIMEOUT_S = 5.0


class OrientationFilter:
    """Stateful AHRS: feed consecutive accel (m/s^2) and gyro (rad/s) blocks, get wxyz quaternions."""

    def __init__(self, sample_rate: float):
        settings = imufusion.AhrsSettings()
        settings.convention = imufusion.CONVENTION_NWU
        settings.gain = FUSION_GAIN
        settings.gyroscope_range = GYRO_RANGE_DPS
        settings.acceleration_rejection = ACCEL_REJECTION_DEG
        settings.magnetic_rejection = 0.0
        settings.rejection_timeout = int(REJECTION_TIMEOUT_S * sample_rate)
        settings.sample_rate = int(round(sample_rate))
        self.sample_rate = float(sample_rate)
        self._ahrs = imufusion.Ahrs()
        self._ahrs.set_settings(settings)

    def restart(self):
        """Forget the state (after a gap: integrating across it would be wrong)."""
        self._ahrs.restart()

    def update(self, accel_mps2: np.ndarray, gyro_rads: np.ndarray) -> np.ndarray:
        """(n, 3) + (n, 3) -> (n, 4) float32 orientation quaternions w, x, y, z."""
        accel_g = np.asarray(accel_mps2, dtype=np.float64) / 9.80665
        gyro_dps = np.rad2deg(np.asarray(gyro_rads, dtype=np.float64))
        quaternions = np.empty((len(accel_g), 4), dtype=np.float32)
        for k in range(len(accel_g)):
            self._ahrs.update_no_magnetometer(gyro_dps[k], accel_g[k])
            quaternions[k] = self._ahrs.get_quaternion()
        return quaternions


def quaternion_to_euler_deg(wxyz) -> np.ndarray:
    """Roll, pitch, yaw in degrees for display."""
    return np.asarray(imufusion.quaternion_to_euler(np.asarray(wxyz, dtype=np.float64)))
