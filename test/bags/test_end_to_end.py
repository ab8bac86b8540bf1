"""The real chain: emulated Cyton, IMU board and FSR board on ptys -> the three driver nodes and the
camera node -> the recorder node -> a bag on disk -> the dataset reader."""
import time

import numpy as np
from rclpy.parameter import Parameter

from rosbags.rosbag2 import Reader

from forceband_bags.dataset import read_session
from forceband_bags.messages import decode_imu_samples
from forceband_bags.typestore import forceband_typestore
from forceband_driver.cyton import protocol
from forceband_driver.emulators.factory import make_emulator, subject_stream
from forceband_driver.emulators.pty_device import Faults
from forceband_driver.fsr.calibration import FsrCalibration
from forceband_driver.mcu.framing import imu_counts_to_si, imu_si_to_counts
from forceband_driver.ros_common import STREAM_QOS, config_file
from forceband_driver.schema import (FRAME_CAMERA, FRAME_EMG, FRAME_FINGERTIPS, FRAME_IMU, SAMPLE_RATE_HZ,
                                     TOPIC_CAMERA, TOPIC_EMG, TOPIC_FINGERTIP_FORCE, TOPIC_IMU)

SECONDS = 3.0
FRAME_OF = {TOPIC_EMG: FRAME_EMG, TOPIC_IMU: FRAME_IMU, TOPIC_FINGERTIP_FORCE: FRAME_FINGERTIPS,
            TOPIC_CAMERA: FRAME_CAMERA}


def _listen(ros_graph):
    """A second subscriber: it may miss the very first messages (discovery), never the last ones."""
    from forceband_msgs.msg import EmgSamples, FingerForces
    from sensor_msgs.msg import Imu

    seen = {"emg": [], "imu": [], "force": []}
    node = ros_graph.node("witness")
    node.create_subscription(EmgSamples, TOPIC_EMG, lambda m: seen["emg"].append(m.first_sample_index), STREAM_QOS)
    node.create_subscription(Imu, TOPIC_IMU, lambda m: seen["imu"].append(m.header.stamp.nanosec), STREAM_QOS)
    node.create_subscription(FingerForces, TOPIC_FINGERTIP_FORCE,
                             lambda m: seen["force"].append(m.first_sample_index), STREAM_QOS)
    return seen


def test_emulators_drivers_recorder_reader(tmp_path, ros_graph):
    from forceband_bags.nodes.recorder_node import RecorderNode
    from forceband_driver.nodes.camera_node import CameraNode
    from forceband_driver.nodes.cyton_node import CytonNode
    from forceband_driver.nodes.fingertip_force_node import FingertipForceNode
    from forceband_driver.nodes.imu_node import ImuNode

    recorder = ros_graph.add(RecorderNode(context=ros_graph.context, parameter_overrides=[
        Parameter("output_dir", value=str(tmp_path)), Parameter("bag_name", value="e2e"),
        Parameter("user_id", value="user00"), Parameter("session_kind", value="calibration"),
        Parameter("action", value="pinch_grasp"), Parameter("object_name", value="mug"),
        Parameter("object_weight_kg", value=0.35)]))
    seen = _listen(ros_graph)
    epoch_ns = time.time_ns()
    emulators = {kind: make_emulator(kind, tmp_path / kind, faults=Faults(), epoch_ns=epoch_ns, record_times=True)
                 for kind in ("cyton", "imu", "fsr")}
    for emulator in emulators.values():
        emulator.start()
    classes = {"cyton": CytonNode, "imu": ImuNode, "fsr": FingertipForceNode}
    drivers = {kind: ros_graph.add(cls(context=ros_graph.context, parameter_overrides=[
        Parameter("port", value=str(emulators[kind].link.path)), Parameter("retry_s", value=0.3)]))
        for kind, cls in classes.items()}
    camera = ros_graph.add(CameraNode(context=ros_graph.context, parameter_overrides=[
        Parameter("fps", value=10.0), Parameter("width", value=160), Parameter("height", value=120)]))
    try:
        assert ros_graph.wait_for(lambda: len(seen["imu"]) >= SECONDS * SAMPLE_RATE_HZ, 30.0), \
            {k: len(v) for k, v in seen.items()}
        for node in drivers.values():
            node.trigger_deactivate()
        time.sleep(0.5)                               # let the last published messages arrive
        topics = {"/forceband/imu": "imu", "/forceband/emg": "emg", "/forceband/fingertip_force": "force"}
        assert ros_graph.wait_for(lambda: all(recorder.recorder.counts()[t] >= len(seen[k]) for t, k in topics.items()),
                                  15.0), (recorder.recorder.counts(), {k: len(v) for k, v in seen.items()})
    finally:
        for emulator in emulators.values():
            emulator.stop()
    report = recorder.stop_recording()
    assert all(not entry["gaps"] for entry in report.values()), report

    session = read_session(tmp_path / "e2e")
    n = session.num_samples
    assert session.emg_first_sample_index == 0
    assert report["/forceband/emg"]["samples"] == n
    assert session.metadata["object_name"] == "mug" and session.metadata["object_weight_kg"] == 0.35

    # Every EMG sample the Cyton sent, once, in order: bag column k is the subject's sample at slot k.
    emg_slots = np.asarray(emulators["cyton"].sent_slots[:n])
    assert np.all(np.diff(emg_slots) == 1), "the emulator skipped a slot"
    subject = subject_stream(0, 0).read(int(max(max(e.sent_slots) for e in emulators.values())) + 2)
    gains = [protocol.DEFAULT_GAIN] * 8
    expected_emg = protocol.counts_to_microvolts(protocol.microvolts_to_counts(subject.emg_uv, gains), gains)
    np.testing.assert_array_equal(session.emg, expected_emg[emg_slots].T)

    # IMU and force matched to each EMG sample come from the same subject instant, within one sample.
    accel, _ = imu_counts_to_si(imu_si_to_counts(subject.accel_mps2, subject.gyro_rads))
    calibration = FsrCalibration.from_yaml(config_file("forceband_driver", "fsr_calibration"))
    force = calibration.to_newtons(calibration.to_adc(subject.force_n))
    valid = np.flatnonzero(session.valid)
    assert len(valid) > 0.9 * n, f"only {len(valid)} of {n} samples have all modalities"
    for name, values, expected in (("imu", session.imu[0:3], accel), ("force", session.force, force)):
        offsets = []
        for k in valid:
            slot = emg_slots[k]
            match = [d for d in (0, -1, 1) if np.allclose(values[:, k], expected[slot + d], atol=1e-4)]
            offsets.append(match[0] if match else None)
        assert None not in offsets, f"{name}: samples not within one period of the EMG grid"

    # Every IMU sample the board sent, once and in order, from its first one.
    with Reader(tmp_path / "e2e") as bag:
        imu_raw = [data for _, _, data in bag.messages([c for c in bag.connections if c.topic == TOPIC_IMU])]
        firsts = {c.topic: forceband_typestore().deserialize_cdr(data, c.msgtype).header.frame_id
                  for c, _, data in bag.messages() if c.topic in FRAME_OF}
    assert firsts == FRAME_OF, "simulated bags (forceband_bags.simulate) stamp these frame ids too"
    stamps, imu_values = decode_imu_samples(imu_raw)
    imu_slots = np.asarray(emulators["imu"].sent_slots[:len(stamps)])
    assert np.all(np.diff(stamps) > 0) and np.all(np.diff(imu_slots) == 1)
    np.testing.assert_allclose(imu_values[:, 0:3], accel[imu_slots], atol=1e-5)
    assert camera.frames > 0 and len(session.frame_stamps_ns) > 0
    assert session.frame_index.max() >= 0 and np.all(np.diff(session.frame_index) >= 0)
