"""Bags written by the ROS-free recorder core from known arrays, so every test can check exact values."""
import types

import numpy as np
import pytest

from forceband_bags import messages
from forceband_bags.recorder import BagRecorder
from forceband_bags.session import SessionMetadata
from forceband_bags.typestore import COMPRESSED_IMAGE_TYPE, EMG_TYPE, FINGER_FORCES_TYPE, IMU_TYPE
from forceband_driver.schema import (ANATOMICAL_CHANNELS, SAMPLE_RATE_HZ, TOPIC_CAMERA, TOPIC_EMG,
                                     TOPIC_FINGERTIP_FORCE, TOPIC_IMU)

START_NS = 1_765_000_000_000_000_000
PERIOD_NS = int(1e9 / SAMPLE_RATE_HZ)


def known_signals(n, seed=0):
    """emg (n, 8), imu (n, 10), force (n, 5): sample k of every stream encodes k, so alignment is checkable."""
    rng = np.random.default_rng(seed)
    k = np.arange(n, dtype=np.float64)
    emg = (k[:, None] * 10 + np.arange(8)[None, :]).astype(np.float32)
    imu = np.concatenate([k[:, None] + np.arange(6)[None, :] / 10, rng.normal(size=(n, 4))], axis=1)
    imu[:, 6:] /= np.linalg.norm(imu[:, 6:], axis=1, keepdims=True)
    force = (k[:, None] + np.arange(5)[None, :] / 10).astype(np.float32)
    return emg, imu.astype(np.float32), force


def write_bag(path, n=2500, block=25, drop_blocks=(), imu_offset_ns=0, with_force=True, video_fps=0.0,
              storage="mcap", session=None, close=True, flush_period_s=1.0):
    """A bag with n samples on every stream, recorded like the drivers publish them."""
    emg, imu, force = known_signals(n)
    recorder = BagRecorder(path, session or SessionMetadata(user_id="user01", session_kind="calibration",
                                                           action="pour", gesture="5_finger"),
                           storage=storage, flush_period_s=flush_period_s).open(START_NS - 10**6)
    recorder.add_topic(TOPIC_EMG, EMG_TYPE)
    recorder.add_topic(TOPIC_IMU, IMU_TYPE)
    if with_force:
        recorder.add_topic(TOPIC_FINGERTIP_FORCE, FINGER_FORCES_TYPE)
    if video_fps:
        recorder.add_topic(TOPIC_CAMERA, COMPRESSED_IMAGE_TYPE)
    stamps = START_NS + np.arange(n, dtype=np.int64) * PERIOD_NS
    imu_raw = messages.encode_imu_samples(stamps + imu_offset_ns, imu[:, 0:3], imu[:, 3:6], imu[:, 6:10])
    next_frame = 0
    for first in range(0, n, block):
        stop = min(n, first + block)
        arrival = int(stamps[stop - 1]) + 2 * 10**6
        for k in range(first, stop):
            recorder.write(TOPIC_IMU, int(stamps[k]) + 10**6, imu_raw[k])
        if first // block not in drop_blocks:
            recorder.write(TOPIC_EMG, arrival, messages.encode_emg_block(
                stamps[first], first, ANATOMICAL_CHANNELS, emg[first:stop], SAMPLE_RATE_HZ))
        if with_force:
            recorder.write(TOPIC_FINGERTIP_FORCE, arrival, messages.encode_force_block(
                stamps[first], first, force[first:stop], SAMPLE_RATE_HZ))
        while video_fps and next_frame / video_fps * 1e9 < stamps[stop - 1] - START_NS:
            stamp = START_NS + int(next_frame / video_fps * 1e9)
            recorder.write(TOPIC_CAMERA, stamp, messages.encode_jpeg(stamp, b"\xff\xd8fake\xff\xd9"))
            next_frame += 1
    if close:
        recorder.close()
    return recorder


@pytest.fixture
def bags():
    """The helpers above, for tests (pytest's importlib mode does not let tests import conftest)."""
    return types.SimpleNamespace(write_bag=write_bag, known_signals=known_signals, START_NS=START_NS,
                                 PERIOD_NS=PERIOD_NS)


@pytest.fixture
def recorder_counts(ros_graph):
    """Latest per-topic message counts the recorder node reports on /diagnostics (a live dict)."""
    from diagnostic_msgs.msg import DiagnosticArray

    counts = {}

    def on_diagnostics(array):
        for status in array.status:
            if status.name.startswith("recorder: "):
                values = {kv.key: kv.value for kv in status.values}
                counts[status.name.split(": ", 1)[1]] = int(values["count"])
    ros_graph.node("diagnostics_listener").create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 50)
    return counts
