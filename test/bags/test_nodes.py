"""The recorder and replay nodes on a real ROS graph: the recorder as its own process (SIGTERM and
SIGKILL), replay onto live topics, and the camera node's JPEG stream."""
import pathlib
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from forceband_bags.dataset import read_session
from forceband_bags.repair import damage_reason, repair

VENV_BIN = pathlib.Path(sys.executable).parent
BLOCK = 10


class StreamPublisher:
    """Publishes known EMG/IMU/force/JPEG streams (sample k encodes k) from a thread, like the drivers."""

    def __init__(self, ros_graph, video=True):
        from forceband_msgs.msg import EmgSamples, FingerForces
        from sensor_msgs.msg import CompressedImage, Imu

        from forceband_driver.ros_common import STREAM_QOS
        from forceband_driver.schema import TOPIC_CAMERA, TOPIC_EMG, TOPIC_FINGERTIP_FORCE, TOPIC_IMU

        self.types = EmgSamples, FingerForces, Imu, CompressedImage
        self.node = ros_graph.node("stream_publisher")
        self.emg = self.node.create_publisher(EmgSamples, TOPIC_EMG, STREAM_QOS)
        self.imu = self.node.create_publisher(Imu, TOPIC_IMU, STREAM_QOS)
        self.force = self.node.create_publisher(FingerForces, TOPIC_FINGERTIP_FORCE, STREAM_QOS)
        self.camera = self.node.create_publisher(CompressedImage, TOPIC_CAMERA, STREAM_QOS) if video else None
        self.blocks = 0
        self.start_ns = time.time_ns()
        self._stop = threading.Event()
        self._thread = None

    def matched(self):
        publishers = [self.emg, self.imu, self.force] + ([self.camera] if self.camera else [])
        return all(p.get_subscription_count() > 0 for p in publishers)

    def publish_block(self):
        EmgSamples, FingerForces, Imu, CompressedImage = self.types
        first = self.blocks * BLOCK
        stamp = self.start_ns + first * 4_000_000
        emg = EmgSamples(sample_rate=250.0, first_sample_index=first, num_samples=BLOCK,
                         channel_names=[f"C{i}" for i in range(8)],
                         data=(np.arange(first, first + BLOCK)[:, None] * 8 + np.arange(8)).ravel().astype(np.float32))
        emg.header.stamp.sec, emg.header.stamp.nanosec = divmod(stamp, 10**9)
        force = FingerForces(sample_rate=250.0, first_sample_index=first, num_samples=BLOCK,
                             force=np.repeat(np.arange(first, first + BLOCK, dtype=np.float32), 5))
        force.header = emg.header
        for k in range(BLOCK):
            imu = Imu()
            imu.header.stamp.sec, imu.header.stamp.nanosec = divmod(stamp + k * 4_000_000, 10**9)
            imu.header.frame_id = "forceband_imu"
            imu.linear_acceleration.x = float(first + k)
            imu.orientation.w = 1.0
            self.imu.publish(imu)
        self.emg.publish(emg)
        self.force.publish(force)
        if self.camera and self.blocks % 4 == 0:
            frame = CompressedImage(format="jpeg", data=b"\xff\xd8frame\xff\xd9")
            frame.header = emg.header
            self.camera.publish(frame)
        self.blocks += 1

    def start(self, period_s=BLOCK / 250.0):
        def run():
            while not self._stop.wait(period_s):
                self.publish_block()
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def stop(self):
        self._stop.set()
        if self._thread:
            self._thread.join(timeout=5)


def _recorder_process(bag, extra=()):
    args = [str(VENV_BIN / "recorder"), "--ros-args", "-p", f"output_dir:={bag.parent}", "-p",
            f"bag_name:={bag.name}", "-p", "user_id:=user04", "-p", "session_kind:=calibration", "-p",
            "flush_period_s:=0.2", "-p", "report_period_s:=0.2", *extra]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(process, how):
    process.send_signal(how)
    try:
        output, _ = process.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        output, _ = process.communicate()
        pytest.fail(f"recorder did not stop on {how}: {output}")
    return output


def _check_stream(session, blocks_min, unflushed_tail=0):
    """Every sample once, in order, from index 0, all modalities aligned sample by sample. A killed
    recorder may have flushed the last EMG blocks before the IMU/force messages of the same samples."""
    n = session.num_samples
    assert n >= blocks_min * BLOCK and n % BLOCK == 0
    assert session.emg_first_sample_index == 0 and session.valid[:n - unflushed_tail].all()
    np.testing.assert_array_equal(session.emg[0], np.arange(n) * 8)
    valid = session.valid
    np.testing.assert_array_equal(session.imu[0][valid], np.arange(n)[valid])
    np.testing.assert_array_equal(session.force[2][valid], np.arange(n)[valid])


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT])
def test_recorder_process_stopped_cleanly_leaves_a_complete_bag(tmp_path, ros_graph, recorder_counts, how):
    bag = tmp_path / "session"
    process = _recorder_process(bag)
    try:
        publisher = StreamPublisher(ros_graph)
        counts = recorder_counts
        assert ros_graph.wait_for(publisher.matched, 30), "recorder never subscribed"
        for _ in range(50):
            publisher.publish_block()
        expected = {"/forceband/emg": 50, "/forceband/fingertip_force": 50, "/forceband/imu": 500,
                    "/camera/image/compressed": 13}
        assert ros_graph.wait_for(lambda: all(counts.get(t) == n for t, n in expected.items()), 30), counts
    finally:
        output = _stop(process, how)
    assert process.returncode == 0, output
    assert damage_reason(bag) == "" and "closed" in output
    session = read_session(bag)
    _check_stream(session, 50)
    assert session.num_samples == 50 * BLOCK
    assert session.metadata["user_id"] == "user04" and session.metadata["session_kind"] == "calibration"
    assert len(session.frame_stamps_ns) == 13 and session.frame_index[0] == 0


def test_recorder_killed_keeps_what_was_flushed(tmp_path, ros_graph, recorder_counts):
    bag = tmp_path / "killed"
    process = _recorder_process(bag)
    publisher = StreamPublisher(ros_graph, video=False)
    try:
        counts = recorder_counts
        assert ros_graph.wait_for(publisher.matched, 30), "recorder never subscribed"
        publisher.start()
        assert ros_graph.wait_for(lambda: counts.get("/forceband/emg", 0) >= 40, 60), counts
        recorded_before = counts["/forceband/emg"]
        assert ros_graph.wait_for(lambda: counts.get("/forceband/emg", 0) >= recorded_before + 40, 60)
        process.send_signal(signal.SIGKILL)
        process.communicate(timeout=30)
    finally:
        publisher.stop()
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert damage_reason(bag)
    result = repair(bag)
    survived = result["counts"]["/forceband/emg"]
    assert survived >= recorded_before
    session = read_session(bag)
    _check_stream(session, survived, unflushed_tail=5 * BLOCK)
    assert session.num_samples == survived * BLOCK
    assert session.metadata["user_id"] == "user04"


def test_replay_republishes_with_original_timing(tmp_path, ros_graph, bags):
    from rclpy.parameter import Parameter

    from forceband_bags.nodes.replay_node import ReplayNode
    from forceband_driver.ros_common import STREAM_QOS
    from forceband_msgs.msg import EmgSamples
    from sensor_msgs.msg import Imu

    bags.write_bag(tmp_path / "bag", n=500, block=25)
    received = {"emg": [], "imu": [], "times": []}
    listener = ros_graph.node("replay_listener")
    listener.create_subscription(EmgSamples, "/forceband/emg",
                                 lambda m: (received["emg"].append(m.first_sample_index),
                                            received["times"].append(time.monotonic())), STREAM_QOS)
    listener.create_subscription(Imu, "/forceband/imu", lambda m: received["imu"].append(m.linear_acceleration.x),
                                 STREAM_QOS)
    replay = ReplayNode(context=ros_graph.context, parameter_overrides=[
        Parameter("bag", value=str(tmp_path / "bag")), Parameter("rate", value=2.0),
        Parameter("start_delay_s", value=1.0), Parameter("exit_when_done", value=False)])
    ros_graph.add(replay)
    assert ros_graph.wait_for(replay.finished.is_set, 60)
    assert ros_graph.wait_for(lambda: len(received["emg"]) == 20 and len(received["imu"]) == 500, 10)
    assert received["emg"] == list(range(0, 500, 25))
    assert received["imu"] == [float(k) for k in range(500)]
    span = received["times"][-1] - received["times"][0]
    assert span >= 0.9 * (475 / 250.0) / 2.0, "replay ran faster than the recording at rate 2"


def test_replay_refuses_a_damaged_bag(tmp_path, bags):
    from forceband_bags.replay import BagPlayback, ReplayError

    bags.write_bag(tmp_path / "bag", n=100)
    (tmp_path / "bag" / "metadata.yaml").unlink()
    with pytest.raises(ReplayError, match="forceband bag repair"):
        BagPlayback(tmp_path / "bag")
    with pytest.raises(ReplayError, match="rate"):
        BagPlayback(tmp_path / "bag", rate=0)


@pytest.mark.parametrize("executable, overrides, reason", [
    ("recorder", ["storage:=zip"], "storage='zip' rejected: storage must be one of mcap, sqlite3"),
    ("recorder", ["flush_period_s:=0.0", "user_id:=7"], "flush_period_s=0.0 rejected: flush_period_s must be > 0 s; "
                                                       "parameter user_id=7 rejected: it must be a string"),
    ("replay", ["bag:=absent", "rate:=0"], "rate=0.0 rejected: rate must be > 0 (1.0 = real time)"),
])
def test_node_executables_exit_2_with_the_reason_for_a_bad_parameter(tmp_path, executable, overrides, reason):
    args = [str(VENV_BIN / executable), "--ros-args"] + [word for item in overrides for word in ("-p", item)]
    result = subprocess.run(args, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert result.returncode == 2 and reason in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and not list(tmp_path.iterdir())      # nothing recorded
