"""camera_node: JPEG frames (sensor_msgs/CompressedImage) on /camera/image/compressed from a V4L2
camera, a video file or the synthetic subject, stamped on the host clock when the frame is captured.
Capture runs in a thread (never in a timer), so a slow camera cannot stall the executor.
Parameters: config/camera_node.yaml."""
import threading

from rclpy.node import Node
from sensor_msgs.msg import CompressedImage

from forceband_driver.camera import CameraError, encode_jpeg, open_source
from forceband_driver.clock import FixedRatePacer
from forceband_driver.ros_common import (STREAM_QOS, DiagnosticsPublisher, ParameterSpec, declare_parameters, non_empty,
                                         non_negative, run_node)
from forceband_driver.schema import FRAME_CAMERA, TOPIC_CAMERA

NODE_NAME = "camera_node"


class CameraNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = declare_parameters(self, (
            ParameterSpec("source", "synthetic", "synthetic, /dev/videoN or a video file path", non_empty,
                          "source must be synthetic, a V4L2 device such as /dev/video0 or a video file path"),
            ParameterSpec("width", 640, "frame width (pixels)", lambda v: 64 <= v <= 7680,
                          "width must be 64..7680 pixels"),
            ParameterSpec("height", 480, "frame height (pixels)", lambda v: 48 <= v <= 4320,
                          "height must be 48..4320 pixels"),
            ParameterSpec("fps", 30.0, "frames per second (a file's own rate wins)", lambda v: 0 < v <= 240,
                          "fps must be in (0, 240]"),
            ParameterSpec("jpeg_quality", 85, "JPEG quality", lambda v: 1 <= v <= 100, "jpeg_quality must be 1..100"),
            ParameterSpec("frame_id", FRAME_CAMERA, "frame of the egocentric camera", non_empty,
                          f"frame_id must name the camera's frame, e.g. {FRAME_CAMERA}"),
            ParameterSpec("loop", True, "restart a video file at its end"),
            ParameterSpec("user_index", 0, "synthetic source: which simulated user", non_negative,
                          "user_index must be >= 0"),
            ParameterSpec("seed", 0, "synthetic source: activity seed"),
        ))
        self._source = open_source(p["source"], p["width"], p["height"], p["fps"], p["loop"], p["user_index"],
                                   p["seed"])
        self._period_s = 1.0 / getattr(self._source, "fps", p["fps"])
        self._quality, self._frame_id = p["jpeg_quality"], p["frame_id"]
        self._publisher = self.create_publisher(CompressedImage, TOPIC_CAMERA, STREAM_QOS)
        self._diagnostics = DiagnosticsPublisher(self, hardware_id=p["source"])
        self.frames = 0
        self._failure = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._capture_loop, daemon=True)
        self._thread.start()
        self.create_timer(2.0, self._report)

    def _capture_loop(self):
        pacer = None if self._source.paced_by_device else FixedRatePacer(self._period_s)
        while not self._stop.is_set():
            if pacer is not None:
                pacer.wait()
            try:
                rgb = self._source.read()
            except CameraError as error:
                self._failure = str(error)
                self.get_logger().error(self._failure)
                return
            stamp_ns = self.get_clock().now().nanoseconds
            if rgb is None:
                self.get_logger().info("video file ended")
                return
            message = CompressedImage(format="jpeg", data=encode_jpeg(rgb, self._quality))
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            message.header.frame_id = self._frame_id
            self._publisher.publish(message)
            self.frames += 1

    def _report(self):
        level = "error" if self._failure else "ok"
        self._diagnostics.publish([("capture", level, self._failure or f"{self.frames} frames", {"frames": self.frames})])

    def destroy_node(self):
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._source.close()
        super().destroy_node()


def main(args=None) -> int:
    return run_node(CameraNode, "forceband_driver", NODE_NAME, args, user_errors=(CameraError,))
