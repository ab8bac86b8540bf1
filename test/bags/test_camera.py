"""The camera node and its frame sources: JPEG frames on the real topic, files and devices."""
import cv2
import numpy as np
import pytest
from rclpy.parameter import Parameter

from forceband_driver.camera import CameraError, VideoFileSource, encode_jpeg, open_source
from forceband_driver.ros_common import STREAM_QOS
from forceband_driver.schema import TOPIC_CAMERA


def test_camera_node_publishes_decodable_jpeg_stamped_on_the_host_clock(ros_graph):
    import time

    from sensor_msgs.msg import CompressedImage

    from forceband_driver.nodes.camera_node import CameraNode

    frames = []
    ros_graph.node("viewer").create_subscription(CompressedImage, TOPIC_CAMERA, frames.append, STREAM_QOS)
    before = time.time_ns()
    ros_graph.add(CameraNode(context=ros_graph.context, parameter_overrides=[
        Parameter("width", value=320), Parameter("height", value=240), Parameter("fps", value=20.0)]))
    assert ros_graph.wait_for(lambda: len(frames) >= 5, 20.0)
    image = cv2.imdecode(np.frombuffer(bytes(frames[0].data), np.uint8), cv2.IMREAD_COLOR)
    assert frames[0].format == "jpeg" and image.shape == (240, 320, 3)
    stamps = [f.header.stamp.sec * 10**9 + f.header.stamp.nanosec for f in frames]
    assert stamps[0] >= before and all(b > a for a, b in zip(stamps, stamps[1:]))
    assert frames[0].header.frame_id == "forceband_camera"


def test_video_file_source_reads_and_loops(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, (96, 64))
    for k in range(3):
        writer.write(np.full((64, 96, 3), 40 * (k + 1), np.uint8))
    writer.release()
    source = VideoFileSource(path, fps=30.0, loop=True)
    means = [source.read().mean() for _ in range(4)]
    assert source.fps == pytest.approx(15.0)
    assert means[0] < means[1] < means[2] and means[3] == pytest.approx(means[0], abs=3)
    source.close()
    once = VideoFileSource(path, fps=30.0, loop=False)
    assert [once.read() is None for _ in range(4)] == [False, False, False, True]


def test_missing_devices_and_files_are_clear_errors(tmp_path):
    with pytest.raises(CameraError, match="no camera at /dev/video97"):
        open_source("/dev/video97")
    with pytest.raises(CameraError, match="does not exist"):
        open_source(str(tmp_path / "missing.mp4"))
    (tmp_path / "not_a_video.mp4").write_text("hello")
    with pytest.raises(CameraError, match="cannot decode"):
        open_source(str(tmp_path / "not_a_video.mp4"))
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :, 0] = 255
    decoded = cv2.imdecode(np.frombuffer(encode_jpeg(rgb), np.uint8), cv2.IMREAD_COLOR)
    assert decoded[..., 2].mean() > 240 and decoded[..., 0].mean() < 15     # red stays red (RGB in, BGR file)


def test_camera_executable_exits_2_with_the_reason_for_a_bad_parameter():
    import pathlib
    import subprocess
    import sys

    result = subprocess.run([str(pathlib.Path(sys.executable).parent / "camera_node"), "--ros-args", "-p",
                             "jpeg_quality:=0", "-p", "width:=32"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "jpeg_quality=0 rejected: jpeg_quality must be 1..100" in result.stderr
    assert "width=32 rejected: width must be 64..7680 pixels" in result.stderr and "Traceback" not in result.stderr
