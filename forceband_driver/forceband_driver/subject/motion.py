"""The wrist IMU: orientation, gyroscope and accelerometer consistent with the scripted forearm motion.

Frames: world x forward from the body, y left, z up. Sensor (on the band, back of the wrist) x along the
forearm towards the hand, y towards the thumb, z out of the back of the hand; at roll = pitch = yaw = 0 the
palm faces down and the two frames coincide. Orientation = yaw(z) * pitch(y) * roll(x), roll being pronation
(-)/supination (+) of the forearm, plus physiological tremor.

The gyroscope is the body-frame rate between consecutive reported orientations, so integrating it
(q[i] = q[i-1] * exp(gyro[i] / fs)) reproduces the reported quaternion up to bias and white noise. The
accelerometer reads specific force R^T (a + g z_up): +9.81 m/s^2 along sensor z when lying palm down.
"""
import numpy as np
from scipy.spatial.transform import Rotation

from forceband_driver.schema import SAMPLE_RATE_HZ
from forceband_driver.subject import constants as k
from forceband_driver.subject.noise import FilteredNoise


class ImuModel:
    """Turns sampled forearm kinematics into IMU readings, carrying the last orientation across blocks."""

    def __init__(self, user, rng):
        self.user = user
        self.rng = rng
        self.tremor = FilteredNoise(rng, 3, k.TREMOR_BAND_HZ, order=2)
        self.previous = None  # last reported orientation (Rotation) and its quaternion sign
        self.previous_wxyz = None

    def synthesize(self, euler_rad, acceleration_world):
        """euler_rad (n, 3) roll, pitch, yaw; acceleration_world (n, 3) gravity excluded.

        Returns accel (n, 3) m/s^2, gyro (n, 3) rad/s, orientation (n, 4) wxyz, gravity direction in the
        sensor frame (n, 3) and the dynamic acceleration in the sensor frame (n, 3)."""
        n = len(euler_rad)
        angles = euler_rad + k.TREMOR_RMS_RAD * self.tremor.draw(n)
        rotation = Rotation.from_euler("ZYX", angles[:, ::-1])
        previous = rotation[:1] if self.previous is None else self.previous
        before = Rotation.concatenate([previous, rotation[:-1]])
        gyro_true = (before.inv() * rotation).as_rotvec() * SAMPLE_RATE_HZ
        self.previous = rotation[-1:]

        wxyz = rotation.as_quat(scalar_first=True)
        wxyz = self._continuous_sign(wxyz)

        inverse = rotation.inv()
        dynamic_sensor = inverse.apply(acceleration_world)
        gravity_sensor = inverse.apply(np.array([0.0, 0.0, -1.0]))
        accel = dynamic_sensor - k.GRAVITY_MPS2 * gravity_sensor + k.ACCEL_NOISE_MPS2 * self.rng.standard_normal((n, 3))
        gyro = gyro_true + self.user.gyro_bias_rads + k.GYRO_NOISE_RADS * self.rng.standard_normal((n, 3))
        return accel, gyro, wxyz, gravity_sensor, dynamic_sensor

    def _continuous_sign(self, wxyz):
        """Picks q or -q (the same rotation) so the quaternion never jumps between samples or blocks."""
        reference = wxyz[:1] if self.previous_wxyz is None else self.previous_wxyz
        chained = np.concatenate([reference, wxyz])
        flips = np.sum(chained[1:] * chained[:-1], axis=1) < 0
        sign = np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)
        wxyz = wxyz * sign[:, None]
        self.previous_wxyz = wxyz[-1:]
        return wxyz
