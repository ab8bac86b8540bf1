import numpy as np
import pytest

from forceband_driver.schema import ANATOMICAL_CHANNELS, IMU_CHANNELS, SAMPLE_RATE_HZ
from forceband_emg2force.preprocessing import FilterConfig, NormalisationStats, Preprocessor, StreamState


def _raw(n, seed=0, channels=8):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / SAMPLE_RATE_HZ
    emg = 800.0 + 30.0 * rng.standard_normal((channels, n)) + 50.0 * np.sin(2 * np.pi * 60.0 * t)
    imu = rng.standard_normal((len(IMU_CHANNELS), n))
    return emg.astype(np.float32), imu.astype(np.float32)


def _fitted(mains_hz=60.0):
    emg, imu = _raw(3000)
    preprocessor = Preprocessor(ANATOMICAL_CHANNELS, FilterConfig(mains_hz=mains_hz))
    preprocessor.fit([(emg, imu)])
    return preprocessor


def test_streamed_blocks_equal_offline_processing():
    """The causal-filter claim: any block split of a stream gives the samples of one offline pass."""
    preprocessor = _fitted()
    emg, imu = _raw(2000, seed=1)
    offline = preprocessor.process(emg, imu, StreamState())
    rng = np.random.default_rng(5)
    edges = np.unique(np.r_[0, np.sort(rng.integers(1, 2000, 40)), 2000])
    state = StreamState()
    streamed = np.concatenate([preprocessor.process(emg[:, a:b], imu[:, a:b], state)
                               for a, b in zip(edges[:-1], edges[1:])], axis=1)
    assert streamed.shape == offline.shape == (len(ANATOMICAL_CHANNELS) + len(IMU_CHANNELS), 2000)
    np.testing.assert_allclose(streamed, offline, rtol=0, atol=1e-5)


def test_filters_remove_dc_offset_and_mains_but_keep_emg_band():
    preprocessor = _fitted()
    t = np.arange(5000) / SAMPLE_RATE_HZ
    def gain(frequency):
        tone = np.tile(np.sin(2 * np.pi * frequency * t), (8, 1)) + 1000.0
        out = preprocessor.filter_emg(tone, StreamState())[:, 2500:]
        return out.std() / np.sin(2 * np.pi * frequency * t[2500:]).std()
    assert gain(60.0) < 0.05 and gain(120.0) < 0.05
    assert gain(3.0) < 0.05
    assert 0.8 < gain(80.0) < 1.2


def test_fifty_hz_notch_is_configurable():
    assert FilterConfig(mains_hz=50.0).notch_frequencies() == (50.0, 100.0)
    assert FilterConfig(mains_hz=60.0).notch_frequencies() == (60.0, 120.0)
    assert FilterConfig(mains_hz=0.0).notch_frequencies() == ()


@pytest.mark.parametrize("kwargs", [{"highpass_hz": 130.0}, {"highpass_hz": 0.0}, {"mains_hz": 55.0}])
def test_invalid_filter_settings_are_rejected_with_a_reason(kwargs):
    with pytest.raises(ValueError, match="highpass_hz|mains_hz"):
        FilterConfig(**kwargs)


def test_round_trip_through_dict_keeps_filters_and_statistics():
    preprocessor = _fitted(mains_hz=50.0)
    restored = Preprocessor.from_dict(preprocessor.to_dict())
    emg, imu = _raw(700, seed=2)
    np.testing.assert_array_equal(restored.process(emg, imu, StreamState()),
                                  preprocessor.process(emg, imu, StreamState()))
    assert restored.filter_config == preprocessor.filter_config


def test_bad_input_is_refused_clearly():
    preprocessor = _fitted()
    emg, imu = _raw(100)
    emg[2, 10] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        preprocessor.process(emg, imu, StreamState())
    with pytest.raises(ValueError, match="EMG block must be"):
        preprocessor.process(emg[:4], imu, StreamState())
    with pytest.raises(ValueError, match="do not match"):
        Preprocessor(ANATOMICAL_CHANNELS, stats=NormalisationStats([1.0] * 3, [0.0] * 10, [1.0] * 10))


def test_strong_contractions_keep_their_amplitude():
    """A recording that rests most of the time: bursts 50 times the rest level must come out 50 times
    larger, not flattened by a clip tuned to the rest periods."""
    rng = np.random.default_rng(3)
    n = 20000
    level = np.where((np.arange(n) // 1000) % 10 == 9, 150.0, 3.0)
    emg = (level * rng.standard_normal((8, n))).astype(np.float32)
    imu = rng.standard_normal((len(IMU_CHANNELS), n)).astype(np.float32)
    preprocessor = Preprocessor(ANATOMICAL_CHANNELS, FilterConfig(mains_hz=0.0))
    preprocessor.fit([(emg, imu)])
    x = preprocessor.process(emg, imu, StreamState())[:8]
    burst, rest = level == 150.0, (level == 3.0) & (np.arange(n) > 500)
    ratio = x[:, burst].std(axis=1) / x[:, rest].std(axis=1)
    assert np.all((ratio > 40) & (ratio < 55)), ratio


def test_orientation_enters_without_heading():
    """Where the user faces is not muscle activity: the same tilt and roll at two headings give the same
    model input, and q and -q (one rotation) read the same."""
    from scipy.spatial.transform import Rotation

    preprocessor = _fitted()
    emg, imu = _raw(500, seed=2)
    rows = slice(IMU_CHANNELS.index("quat_w"), IMU_CHANNELS.index("quat_z") + 1)
    inputs = []
    for yaw, sign in ((0.0, 1.0), (2.1, -1.0)):
        turned = imu.copy()
        angles = np.column_stack([np.full(500, yaw), np.linspace(-0.3, 0.2, 500), np.linspace(0.0, 1.4, 500)])
        turned[rows] = sign * Rotation.from_euler("ZYX", angles).as_quat(scalar_first=True).T
        inputs.append(preprocessor.process(emg, turned, StreamState()))
    np.testing.assert_allclose(inputs[0], inputs[1], atol=1e-5)
