"""The IMU trace is consistent with the scripted motion: gyro integrates to orientation, gravity is right."""
import numpy as np
from scipy.spatial.transform import Rotation

from forceband_driver.schema import SAMPLE_RATE_HZ
from forceband_driver.subject import UserProfile


def _rotations(wxyz):
    return Rotation.from_quat(wxyz.astype(float), scalar_first=True)


def test_gyro_is_the_derivative_of_the_orientation(session):
    s = session(2, action="pour", gesture="5_finger", duration_s=30.0, seed=1)
    bias = UserProfile.from_seed(2).gyro_bias_rads
    q = _rotations(s.orientation_wxyz)
    step = (q[:-1].inv() * q[1:]).as_rotvec() * SAMPLE_RATE_HZ
    residual = s.gyro_rads[1:] - bias - step
    assert np.abs(residual).std() < 0.01  # white gyro noise only
    assert np.abs(step).max() > 1.0  # real rotations, not a still hand

    integrated = q[0]
    estimates = [integrated]
    for rate in s.gyro_rads[1:].astype(float) - bias:
        integrated = integrated * Rotation.from_rotvec(rate / SAMPLE_RATE_HZ)
        estimates.append(integrated)
    error = (Rotation.concatenate(estimates).inv() * q).magnitude()
    assert error.max() < 0.05, error.max()


def test_accelerometer_reads_gravity_in_the_sensor_frame(session):
    s = session(2, action="pour", gesture="5_finger", duration_s=30.0, seed=1)
    expected = _rotations(s.orientation_wxyz).inv().apply([0.0, 0.0, 9.81])
    speed = np.linalg.norm(np.gradient(s.hand_position_m.astype(float), axis=0), axis=1) * SAMPLE_RATE_HZ
    still = speed < 1e-4
    assert still.mean() > 0.1
    assert np.abs(s.accel_mps2[still] - expected[still]).mean() < 0.1
    moving = np.linalg.norm(s.accel_mps2 - expected, axis=1)
    assert moving.max() > 1.0  # reaching and lifting accelerate the wrist


def test_actions_have_their_characteristic_motion(session):
    def roll_range(action):
        s = session(action=action, gesture="2_finger", duration_s=40.0, seed=2)
        roll = _rotations(s.orientation_wxyz).as_euler("ZYX")[:, 2]
        return np.ptp(roll), np.ptp(s.hand_position_m[:, 2]), np.ptp(s.hand_position_m[:, 1])

    pour_roll, _, _ = roll_range("pour")
    twist_roll, _, _ = roll_range("open_close")
    pinch_roll, pinch_lift, _ = roll_range("pinch_grasp")
    _, carry_lift, carry_sideways = roll_range("pick_and_place")
    assert pour_roll > 1.2 and twist_roll > 0.5 and pinch_roll < 0.8
    assert carry_lift > 0.07 and carry_sideways > 0.1


def test_tremor_shows_in_the_gyro(session):
    from scipy import signal

    s = session(action="pinch_grasp", gesture="2_finger", duration_s=60.0, seed=3)
    freqs, psd = signal.welch(s.gyro_rads[:, 0], fs=SAMPLE_RATE_HZ, nperseg=1024)
    tremor = psd[(freqs > 8) & (freqs < 12)].mean()
    above = psd[(freqs > 30) & (freqs < 60)].mean()
    assert tremor > 3 * above
