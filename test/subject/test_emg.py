"""The sEMG has the properties the paper's pipeline relies on: band, force coupling, recruitment, layouts."""
import numpy as np
from scipy import signal

from forceband_driver.schema import ANATOMICAL_CHANNELS, FINGERS, SAMPLE_RATE_HZ

FS = SAMPLE_RATE_HZ
CH = {name: i for i, name in enumerate(ANATOMICAL_CHANNELS)}
FI = {name: i for i, name in enumerate(FINGERS)}


def _band(emg, mains_hz=60.0):
    """20-120 Hz band with the hum and its harmonic notched out (what a front end would do)."""
    x = signal.sosfiltfilt(signal.butter(4, [20, 120], "bandpass", fs=FS, output="sos"), emg.astype(float), axis=0)
    for hum in (mains_hz, 2 * mains_hz):
        b, a = signal.iirnotch(hum, 20, fs=FS)
        x = signal.filtfilt(b, a, x, axis=0)
    return x


def _envelope(emg, mains_hz=60.0):
    return signal.sosfiltfilt(signal.butter(2, 3.0, fs=FS, output="sos"), np.abs(_band(emg, mains_hz)), axis=0)


def _corr(a, b):
    return float(np.corrcoef(a, b)[0, 1])


def test_power_lies_in_the_semg_band_apart_from_hum_dc_and_artifacts(session):
    s = session(action="pinch_grasp", gesture="5_finger", duration_s=60.0, seed=2)
    freqs, psd = signal.welch(s.emg_uv - s.emg_uv.mean(0), fs=FS, nperseg=512, axis=0)
    hum = np.zeros_like(freqs, dtype=bool)
    for f0 in (60.0, 120.0):
        hum |= np.abs(freqs - f0) < 2.0
    artifacts = freqs < 12.0  # electrode DC drift and motion artifacts live below ~12 Hz
    band = (freqs >= 20.0) & ~hum
    fraction = psd[band].sum(0) / psd[~hum & ~artifacts].sum(0)
    assert (fraction > 0.9).all(), fraction
    # the hum is there (raw stays raw) and sits at the mains frequency asked for
    freqs, psd = signal.welch(s.emg_uv - s.emg_uv.mean(0), fs=FS, nperseg=4096, axis=0)
    peak_60 = psd[np.argmin(np.abs(freqs - 60.0))]
    neighbours = psd[(np.abs(freqs - 60.0) > 4) & (np.abs(freqs - 60.0) < 10)].mean(0)
    assert (peak_60 > 3 * neighbours).all()


def test_mains_frequency_follows_the_argument(session):
    s = session(duration_s=20.0, seed=2, mains_hz=50.0)
    freqs, psd = signal.welch(s.emg_uv - s.emg_uv.mean(0), fs=FS, nperseg=1024, axis=0)
    at = lambda f: psd[np.argmin(np.abs(freqs - f))].mean()
    assert at(50.0) > 3 * at(60.0)


def test_raw_signal_keeps_dc_offsets_and_realistic_amplitudes(session):
    s = session(action="pick_and_place", gesture="5_finger", duration_s=60.0, seed=3)
    assert np.abs(s.emg_uv.mean(0)).max() > 500  # electrode offsets: raw Cyton data is not centred
    rms = _band(s.emg_uv).std(0)
    assert (rms > 2).all() and (rms < 300).all(), rms  # tens of microvolts, not volts or nanovolts
    strong = np.abs(_band(s.emg_uv)).max(0)
    assert strong.max() > 50, strong


def test_envelopes_follow_the_force_of_the_fingers_each_muscle_serves(session):
    """FPL (thumb flexor) follows thumb force; FDP and FDS (finger flexors) follow the four fingers."""
    s = session(action="pinch_grasp", gesture="in_the_wild", duration_s=120.0, seed=4)
    env = _envelope(s.emg_uv)
    thumb, fingers = s.force_n[:, FI["thumb"]], s.force_n[:, 1:].sum(1)
    assert _corr(env[:, CH["FPL"]], thumb) > 0.6
    assert _corr(env[:, CH["FDP"]], fingers) > 0.6
    assert _corr(env[:, CH["FDS"]], fingers) > 0.6
    # a flexor follows force much better than a thumb extensor, which mostly co-contracts or opens the hand
    assert _corr(env[:, CH["FPL"]], thumb) > _corr(env[:, CH["EPB"]], thumb) + 0.2


def test_spectrum_shifts_up_with_activation(session):
    """Recruitment: stronger contraction => higher mean frequency (what the spectrogram branch can use)."""
    s = session(action="pinch_grasp", gesture="5_finger", duration_s=120.0, seed=5)
    x = _band(s.emg_uv)[:, CH["FDS"]]
    freqs, times, spec = signal.stft(x, fs=FS, nperseg=128)
    power = np.abs(spec) ** 2
    mean_frequency = (freqs[:, None] * power).sum(0) / power.sum(0)
    force = np.interp(times, np.arange(len(s)) / FS, s.force_n[:, 1:].sum(1))
    contact = force > 1.0
    strong = contact & (force > np.percentile(force[contact], 75))
    light = contact & (force < np.percentile(force[contact], 25))
    assert mean_frequency[strong].mean() > mean_frequency[light].mean() + 3.0


def test_even_layout_channels_are_more_alike_than_anatomical(session):
    def mean_cross_correlation(layout, user):
        s = session(user, layout=layout, action="pinch_grasp", gesture="5_finger", duration_s=60.0, seed=6)
        c = np.corrcoef(_band(s.emg_uv).T)
        return np.abs(c[~np.eye(len(c), dtype=bool)]).mean()

    for user in (0, 1, 2):
        assert mean_cross_correlation("even", user) > mean_cross_correlation("anatomical", user) + 0.03


def test_low_frequency_artifacts_follow_wrist_motion(session):
    s = session(action="pick_and_place", gesture="3_finger", duration_s=60.0, seed=7)
    sos = signal.butter(2, [0.5, 12.0], "bandpass", fs=FS, output="sos")
    low = signal.sosfiltfilt(sos, s.emg_uv.astype(float), axis=0)
    motion = signal.sosfiltfilt(sos, np.column_stack([s.accel_mps2, s.gyro_rads[:, 0]]).astype(float), axis=0)
    explained = []
    for channel in range(low.shape[1]):
        coef, *_ = np.linalg.lstsq(motion, low[:, channel], rcond=None)
        explained.append(1 - np.var(low[:, channel] - motion @ coef) / np.var(low[:, channel]))
    assert np.median(explained) > 0.3, explained


def test_users_differ_in_their_electrode_view(session):
    """Electrode shift and gains: the same activity looks different on two users' bands."""
    a = session(1, action="pinch_grasp", gesture="2_finger", duration_s=30.0, seed=8)
    b = session(2, action="pinch_grasp", gesture="2_finger", duration_s=30.0, seed=8)
    ratio = _band(a.emg_uv).std(0) / _band(b.emg_uv).std(0)
    assert ratio.max() / ratio.min() > 1.3


def test_posture_drives_muscles_without_any_fingertip_force(stream):
    """Holding the hand up palm-down recruits the wrist extensors (ED) against gravity with no contact at all:
    muscle activity that only the IMU (orientation, height via motion) can explain."""
    from scipy.spatial.transform import Rotation

    s = stream(1, 3, 10)
    env = _envelope(s.emg_uv)
    free = s.force_n.max(1) < 0.05
    gravity = Rotation.from_quat(s.orientation_wxyz.astype(float), scalar_first=True).inv().apply([0.0, 0.0, -1.0])
    height = s.hand_position_m[:, 2]
    lifted_palm_down = free & (height > 0.12) & (gravity[:, 2] < -0.9)
    resting = free & (height < 0.065)
    assert lifted_palm_down.sum() > 250 and resting.sum() > 2500
    ratio = env[lifted_palm_down].mean(0) / env[resting].mean(0)
    assert ratio[CH["ED"]] > 2.5, ratio


def test_sustained_contraction_fatigues_the_muscle():
    """Minutes of steady activation: amplitude rises and the spectrum compresses (classic fatigue signs).
    The same band at a light activation is the reference, so only the activation-dependent part counts."""
    from forceband_driver.subject import UserProfile
    from forceband_driver.subject.constants import MUSCLES
    from forceband_driver.subject.emg import EmgModel

    n = int(180 * FS)

    def fds_channel(level):
        model = EmgModel(UserProfile.from_seed(0), "anatomical", 0.0, np.random.default_rng(1),
                         np.random.default_rng(2))
        activation = np.full((n, len(MUSCLES)), level)
        x = _band(model.synthesize(activation, np.zeros((n, 3)), np.zeros(n), np.zeros(n)))[:, CH["FDS"]]
        return x[: int(10 * FS)], x[-int(10 * FS):]

    early, late = fds_channel(0.3)
    light_early, light_late = fds_channel(0.03)
    assert late.std() / early.std() > 1.2 * light_late.std() / light_early.std()

    def mean_frequency(segment):
        freqs, psd = signal.welch(segment, fs=FS, nperseg=256)
        return (freqs * psd).sum() / psd.sum()

    assert mean_frequency(late) < mean_frequency(early) - 2.0


def test_forearm_roll_slides_the_muscles_under_the_electrodes():
    """Limb-position effect: the same FDS activity seen at two forearm rolls reaches the channels in a
    different proportion (the muscle slides towards the FDP electrode as the forearm supinates)."""
    from forceband_driver.subject import UserProfile
    from forceband_driver.subject.constants import MUSCLES
    from forceband_driver.subject.emg import EmgModel

    n = int(20 * FS)
    activation = np.zeros((n, len(MUSCLES)))
    activation[:, MUSCLES.index("FDS")] = 0.3

    def channel_rms(roll_rad):
        model = EmgModel(UserProfile.from_seed(0), "anatomical", 0.0, np.random.default_rng(1),
                         np.random.default_rng(2))
        emg = _band(model.synthesize(activation, np.zeros((n, 3)), np.full(n, roll_rad), np.zeros(n)))
        return emg[int(2 * FS):].std(axis=0)

    neutral, supinated = channel_rms(0.0), channel_rms(1.2)
    ratio_neutral = neutral[CH["FDP"]] / neutral[CH["FDS"]]
    ratio_supinated = supinated[CH["FDP"]] / supinated[CH["FDS"]]
    assert ratio_supinated > 1.5 * ratio_neutral, (ratio_neutral, ratio_supinated)
