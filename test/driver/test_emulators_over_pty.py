"""The drivers' serial cores against the emulators over real pseudo-terminals: what the emulator
encoded from the subject is what the session decodes, through garbage, drops, unplugging, a
wrong device and a silent one; BrainFlow, an unrelated client, reads the same microvolts."""
import os
import time

import numpy as np
import pytest

from forceband_driver.cyton import protocol
from forceband_driver.cyton.session import CytonSession
from forceband_driver.emulators.pty_device import Faults
from forceband_driver.fsr.calibration import FsrCalibration
from forceband_driver.mcu import framing
from forceband_driver.mcu.session import McuSession, decode_imu
from forceband_driver.ros_common import config_file
from forceband_driver.serial_link import SerialLink


def wait_until(predicate, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.02)
    return predicate()


class Collector:
    def __init__(self):
        self.runs = []

    def __call__(self, runs):
        self.runs.extend(runs)

    @property
    def samples(self):
        return sum(run.num_samples for run in self.runs)

    def indexed(self):
        """(indices (n,), values (n, C)) of everything received."""
        indices = np.concatenate([np.arange(r.first_index, r.first_index + r.num_samples) for r in self.runs])
        return indices, np.concatenate([r.values for r in self.runs])


def stream_cyton(path, seconds, gain=24, daisy=False, retry_s=0.3):
    collector = Collector()
    session = CytonSession(gain, daisy, collector)
    link = SerialLink(str(path), protocol.BAUD_RATE, session, retry_s=retry_s, name="Cyton")
    link.open()
    link.set_streaming(True)
    statuses = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        statuses.append(link.status)
        time.sleep(0.05)
    link.close()
    return collector, session, statuses


def expected_microvolts(subject_rows, slots, gain=24, daisy=False, seed=0):
    signals, slots = subject_rows(slots, seed=seed)
    emg = signals.emg_uv[slots]
    if daisy:
        even, _ = subject_rows(slots, seed=seed, layout="even")
        emg = np.concatenate([emg, even.emg_uv[slots]], axis=1)
    counts = protocol.microvolts_to_counts(emg, [gain] * emg.shape[1])
    return protocol.counts_to_microvolts(counts, [gain] * emg.shape[1])


def test_cyton_stream_is_lossless_and_bit_exact(emulate, subject_rows):
    emulator = emulate("cyton")
    collector, session, _ = stream_cyton(emulator.link.path, 2.0, gain=8)
    indices, values = collector.indexed()
    assert collector.samples > 250 and session.stream.dropped == 0 and session.parser.garbage_bytes == 0
    assert indices.tolist() == list(range(len(indices)))
    assert len(indices) <= emulator.sent_samples
    np.testing.assert_array_equal(values, expected_microvolts(subject_rows, emulator.sent_slots[:len(indices)], gain=8))


def test_daisy_pairs_give_16_channels_at_125_hz(emulate, subject_rows):
    emulator = emulate("cyton", daisy=True)
    collector, session, _ = stream_cyton(emulator.link.path, 2.0, daisy=True)
    indices, values = collector.indexed()
    assert session.sample_rate == 125.0 and values.shape[1] == 16 and len(indices) > 125
    assert indices.tolist() == list(range(len(indices))) and session.pairer.unpaired == 0
    pair_slots = emulator.sent_slots[0:2 * len(indices):2]          # the Daisy (even) packet of each pair
    np.testing.assert_array_equal(values, expected_microvolts(subject_rows, pair_slots, daisy=True))


@pytest.mark.parametrize("faults", [Faults(garbage_rate=0.05), Faults(drop_rate=0.05)], ids=["garbage", "drops"])
def test_faults_lose_samples_but_never_corrupt_or_misplace_them(emulate, faults, subject_rows):
    emulator = emulate("cyton", faults=faults, seed=3)
    collector, session, _ = stream_cyton(emulator.link.path, 2.5)
    indices, values = collector.indexed()
    first_slot = emulator.sent_slots[0]
    assert len(indices) > 400
    # every decoded sample is the subject sample of the slot its index says, so gaps are accounted exactly
    np.testing.assert_array_equal(values, expected_microvolts(subject_rows, first_slot + indices, seed=3))
    if faults.drop_rate:
        assert session.stream.dropped > 0
        assert session.stream.dropped + session.stream.samples_received == indices[-1] + 1
    else:
        assert session.parser.garbage_bytes > 0


def test_unplug_replug_reconnects_and_accounts_the_gap(emulate, subject_rows):
    emulator = emulate("imu", faults=Faults(unplug_after_s=1.0, unplug_for_s=1.0))
    collector = Collector()
    session = McuSession(framing.IMU_DEVICE, framing.IMU_PAYLOAD, decode_imu, collector)
    link = SerialLink(str(emulator.link.path), framing.BAUD_RATE, session, retry_s=0.2, name="IMU board")
    link.open()
    link.set_streaming(True)
    saw_error = wait_until(lambda: link.status.state == "error", 3.0)
    error_message = link.status.message
    assert wait_until(lambda: link.status.reconnects == 1 and link.status.state == "streaming", 5.0)
    time.sleep(0.5)
    link.close()
    assert saw_error and str(emulator.link.path) in error_message
    indices, values = collector.indexed()
    gap = np.flatnonzero(np.diff(indices) > 1)
    assert len(gap) == 1 and indices[gap[0] + 1] - indices[gap[0]] > 200          # ~1 s + handshake
    # the index after the gap matches the device's own slot count to within 5 samples (20 ms of read delay)
    slots = np.asarray(emulator.sent_slots[:len(indices)]) - emulator.sent_slots[0]
    assert np.max(np.abs(indices - slots)) <= 5
    signals, _ = subject_rows([emulator.sent_slots[len(indices) - 1]])
    accel = values[-1, :3]
    assert np.allclose(accel, signals.accel_mps2[emulator.sent_slots[len(indices) - 1]], atol=0.01)


def test_fsr_forces_match_the_subject_through_the_calibration(emulate, subject_rows):
    emulator = emulate("fsr", user=2)
    calibration = FsrCalibration.from_yaml(config_file("forceband_driver", "fsr_calibration"))
    collector = Collector()
    session = McuSession(framing.FSR_DEVICE, framing.FSR_PAYLOAD, calibration.to_newtons, collector)
    link = SerialLink(str(emulator.link.path), framing.BAUD_RATE, session, name="FSR board")
    link.open()
    link.set_streaming(True)
    assert wait_until(lambda: collector.samples > 300, 5.0)
    link.close()
    indices, forces = collector.indexed()
    signals, slots = subject_rows(emulator.sent_slots[:len(indices)], user=2)
    truth = signals.force_n[slots]
    np.testing.assert_allclose(forces, calibration.to_newtons(calibration.to_adc(truth)), atol=1e-5)
    assert np.max(np.abs(forces - np.clip(truth, 0, 35.0))) < 0.1


def test_wrong_device_and_silent_device_give_clear_errors(emulate, tmp_path):
    emulator = emulate("cyton")
    session = McuSession(framing.IMU_DEVICE, framing.IMU_PAYLOAD, decode_imu, Collector())
    link = SerialLink(str(emulator.link.path), framing.BAUD_RATE, session, retry_s=5.0, name="IMU board")
    link.open()
    assert wait_until(lambda: link.status.state == "error", 5.0)
    assert "expected a FORCEBAND-IMU" in link.status.message
    link.close()

    master, slave = os.openpty()                      # a port where nothing ever answers
    silent = tmp_path / "silent"
    os.symlink(os.ttyname(slave), silent)
    try:
        link = SerialLink(str(silent), protocol.BAUD_RATE, CytonSession(24, False, Collector()), retry_s=5.0)
        link.open()
        assert wait_until(lambda: link.status.state == "error", 10.0)
        assert "did not answer the soft reset 'v'" in link.status.message
        link.close()
    finally:
        os.close(master)
        os.close(slave)

    link = SerialLink(str(tmp_path / "nothing-here"), protocol.BAUD_RATE, CytonSession(24, False, Collector()))
    link.open()
    assert wait_until(lambda: link.status.state == "error", 3.0)
    assert "cannot open" in link.status.message and "`port` parameter" in link.status.message
    link.close()


@pytest.mark.parametrize("daisy", [False, True], ids=["cyton", "cyton_daisy"])
def test_brainflow_reads_the_emulated_cyton(emulate, daisy, subject_rows):
    from brainflow.board_shim import BoardIds, BoardShim, BrainFlowInputParams

    BoardShim.disable_board_logger()
    board_id = (BoardIds.CYTON_DAISY_BOARD if daisy else BoardIds.CYTON_BOARD).value
    emulator = emulate("cyton", daisy=daisy)
    params = BrainFlowInputParams()
    params.serial_port = str(emulator.link.path)
    board = BoardShim(board_id, params)
    board.prepare_session()
    try:
        board.start_stream()
        time.sleep(1.5)
        board.stop_stream()
        data = board.get_board_data()
    finally:
        board.release_session()
    eeg = data[BoardShim.get_eeg_channels(board_id)].T
    assert len(eeg) > (100 if daisy else 250)
    slots = emulator.sent_slots[0:2 * len(eeg):2] if daisy else emulator.sent_slots[:len(eeg)]
    np.testing.assert_allclose(eeg, expected_microvolts(subject_rows, slots, daisy=daisy), rtol=1e-6, atol=1e-3)
    if not daisy:
        accel = data[BoardShim.get_accel_channels(board_id)].T
        assert np.any(accel != 0)
        counters = data[BoardShim.get_package_num_channel(board_id)]
        assert np.all(np.diff(counters) % 256 == 1)
