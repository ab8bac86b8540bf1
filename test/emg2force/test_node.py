"""emg2force_node on real topics: a test node publishes EmgSamples and Imu, FingerForces come back."""
import dataclasses

import numpy as np
import pytest
from rclpy.parameter import Parameter

from forceband_driver.ros_common import STREAM_QOS
from forceband_driver.schema import SAMPLE_RATE_HZ, TOPIC_DIAGNOSTICS, TOPIC_EMG, TOPIC_FINGER_FORCES_ESTIMATED, TOPIC_IMU

BLOCK = 25


def _start(ros_graph, model_path):
    from forceband_emg2force.nodes.emg2force_node import Emg2ForceNode

    node = Emg2ForceNode(context=ros_graph.context,
                         parameter_overrides=[Parameter("model_path", value=str(model_path)),
                                              Parameter("diagnostics_period_s", value=0.2)])
    return ros_graph.add(node)


def _wiring(ros_graph):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Imu

    from forceband_msgs.msg import EmgSamples, FingerForces

    peer = ros_graph.node("emg2force_test_peer")
    received, diagnostics = [], []
    peer.create_subscription(FingerForces, TOPIC_FINGER_FORCES_ESTIMATED, received.append, STREAM_QOS)
    peer.create_subscription(DiagnosticArray, TOPIC_DIAGNOSTICS, diagnostics.append, 50)
    emg = peer.create_publisher(EmgSamples, TOPIC_EMG, STREAM_QOS)
    imu = peer.create_publisher(Imu, TOPIC_IMU, STREAM_QOS)
    return emg, imu, received, diagnostics


def _publish_blocks(emg_publisher, imu_publisher, recording, blocks, channel_names=None):
    from sensor_msgs.msg import Imu

    from forceband_msgs.msg import EmgSamples

    period_ns = int(1e9 / SAMPLE_RATE_HZ)
    base_ns = 1_700_000_000 * 1_000_000_000
    sent = []
    for block in range(blocks):
        first = block * BLOCK
        for i in range(first, first + BLOCK):
            message = Imu()
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(base_ns + i * period_ns, 1_000_000_000)
            a = recording.imu[:, i].astype(float)
            message.linear_acceleration.x, message.linear_acceleration.y, message.linear_acceleration.z = a[0:3]
            message.angular_velocity.x, message.angular_velocity.y, message.angular_velocity.z = a[3:6]
            message.orientation.w, message.orientation.x, message.orientation.y, message.orientation.z = a[6:10]
            imu_publisher.publish(message)
        message = EmgSamples()
        stamp = base_ns + first * period_ns
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        message.sample_rate = SAMPLE_RATE_HZ
        message.first_sample_index = first
        message.channel_names = list(channel_names or recording.channel_names)
        message.num_samples = BLOCK
        message.data = recording.emg[:, first:first + BLOCK].T.astype(np.float32).ravel().tolist()
        emg_publisher.publish(message)
        sent.append((first, stamp))
    return sent


def test_forces_come_back_stamped_like_the_emg_blocks(ros_graph, tiny_checkpoint, tiny_recordings):
    _start(ros_graph, tiny_checkpoint)
    emg, imu, received, diagnostics = _wiring(ros_graph)
    assert ros_graph.wait_for(lambda: emg.get_subscription_count() > 0 and imu.get_subscription_count() > 0)
    sent = _publish_blocks(emg, imu, tiny_recordings[0], blocks=12)
    assert ros_graph.wait_for(lambda: sum(m.num_samples for m in received) >= 12 * BLOCK, timeout_s=30)
    got = [(m.first_sample_index, m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec) for m in received]
    assert got == sent
    for message in received:
        forces = np.asarray(message.force).reshape(message.num_samples, 5)
        assert message.num_samples == BLOCK and np.all(forces >= 0) and message.sample_rate == SAMPLE_RATE_HZ
    assert ros_graph.wait_for(lambda: any(s.name.endswith("latency") for d in diagnostics for s in d.status),
                              timeout_s=10)


def test_a_nan_block_is_dropped_and_reported_and_the_stream_goes_on(ros_graph, tiny_checkpoint, tiny_recordings):
    _start(ros_graph, tiny_checkpoint)
    emg, imu, received, diagnostics = _wiring(ros_graph)
    assert ros_graph.wait_for(lambda: emg.get_subscription_count() > 0 and imu.get_subscription_count() > 0)
    recording = tiny_recordings[0]
    broken = recording.emg.copy()
    broken[0, 3 * BLOCK + 5] = np.nan
    sent = _publish_blocks(emg, imu, dataclasses.replace(recording, emg=broken), blocks=12)
    assert ros_graph.wait_for(lambda: sum(m.num_samples for m in received) >= 11 * BLOCK, timeout_s=30)
    assert [m.first_sample_index for m in received] == [first for first, _ in sent if first != 3 * BLOCK]
    assert all(np.all(np.isfinite(m.force)) for m in received)

    def reported():
        return any("non-finite input dropped: 1 EMG blocks" in s.message for d in diagnostics for s in d.status)
    assert ros_graph.wait_for(reported, timeout_s=10)


def test_a_stream_with_other_channels_is_refused_with_a_clear_error(ros_graph, tiny_checkpoint, tiny_recordings):
    _start(ros_graph, tiny_checkpoint)
    emg, imu, received, diagnostics = _wiring(ros_graph)
    assert ros_graph.wait_for(lambda: emg.get_subscription_count() > 0)
    _publish_blocks(emg, imu, tiny_recordings[0], blocks=3, channel_names=[f"EVEN{i}" for i in range(1, 9)])

    from diagnostic_msgs.msg import DiagnosticStatus

    def refused():
        return any(s.level == DiagnosticStatus.ERROR for d in diagnostics for s in d.status
                   if "trained on 8 EMG channels" in s.message)
    assert ros_graph.wait_for(refused, timeout_s=15)
    assert received == []


def test_missing_checkpoint_stops_the_node_with_advice(ros_graph, tmp_path):
    from forceband_emg2force.nodes.emg2force_node import SetupError

    with pytest.raises(SetupError, match="forceband train"):
        _start(ros_graph, tmp_path / "absent.pt")


def test_rate_hz_is_live_and_the_rest_needs_a_restart(ros_graph, tiny_checkpoint):
    node = _start(ros_graph, tiny_checkpoint)
    refused = node.set_parameters([Parameter("rate_hz", value=0.0)])[0]
    assert not refused.successful and "rate_hz must be in (0, 250] Hz" in refused.reason
    assert node.set_parameters([Parameter("rate_hz", value=100)])[0].successful
    assert node._timer.timer_period_ns == 10_000_000
    restart = node.set_parameters([Parameter("threads", value=2)])[0]
    assert not restart.successful and "restart the node with --ros-args -p threads:=2" in restart.reason


def test_executable_exits_2_with_the_reason_for_bad_parameters():
    import pathlib
    import subprocess
    import sys

    result = subprocess.run([str(pathlib.Path(sys.executable).parent / "emg2force_node"), "--ros-args",
                             "-p", "rate_hz:=0.0"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "model_path='' rejected: pass a checkpoint" in result.stderr
    assert "rate_hz=0.0 rejected: rate_hz must be in (0, 250] Hz" in result.stderr and "Traceback" not in result.stderr
