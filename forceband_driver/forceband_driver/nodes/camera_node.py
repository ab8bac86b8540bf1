"""camera_node: JPEG frames (sensor_msgs/CompressedImage) on /camera/image/compressed from a V4L2
camera, a video file or the synthetic subject, stamped on the host clock when the frame is captured.
Capture runs in a thread (never in a timer), so a slow camera cannot stall the executor.
Parameters: config/camera_node.yaml."""
import threading
import time

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage

from forceband_driver.camera import CameraError, encode_jpeg, open_source
from forceband_driver.ros_common import STREAM_QOS, DiagnosticsPublisher, run_node
from forceband_driver.schema import FRAME_CAMERA, TOPIC_CAMERA

NODE_NAME = "camera_node"


class CameraNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        describe = lambda text: ParameterDescriptor(description=text)  # noqa: E731
        self.declare_parameter("source", "synthetic", describe("synthetic, /dev/videoN or a video file path"))
        self.declare_parameter("width", 640, describe("frame width (pixels)"))
        self.declare_parameter("height", 480, describe("frame height (pixels)"))
        self.declare_parameter("fps", 30.0, describe("frames per second (a file's own rate wins)"))
        self.declare_parameter("jpeg_quality", 85, describe("JPEG quality 1..100"))
        self.declare_parameter("frame_id", FRAME_CAMERA, describe("frame of the egocentric camera"))
        self.declare_parameter("loop", True, describe("restart a video file at its end"))
        self.declare_parameter("user_index", 0, describe("synthetic source: which simulated user"))
        self.declare_parameter("seed", 0, describe("synthetic source: activity seed"))
        value = lambda name: self.get_parameter(name).value  # noqa: E731
        width, height, fps, quality = value("width"), value("height"), value("fps"), value("jpeg_quality")
        if not (64 <= width <= 7680 and 48 <= height <= 4320):
            raise CameraError(f"frame size {width}x{height} outside 64x48 .. 7680x4320")
        if not 0 < fps <= 240:
            raise CameraError(f"fps must be in (0, 240], got {fps}")
        if not 1 <= quality <= 100:
            raise CameraError(f"jpeg_quality must be 1..100, got {quality}")
        self._source = open_source(value("source"), width, height, fps, value("loop"), value("user_index"),
                                   value("seed"))
        self._period_s = 1.0 / getattr(self._source, "fps", fps)
        self._quality, self._frame_id = quality, value("frame_id")
        self._publisher = self.create_publisher(CompressedImage, TOPIC_CAMERA, STREAM_QOS)
        self._diagnostics = DiagnosticsPublisher(self, hardware_id=value("source"))
        self.frames = 0
        self._failure = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._capture_loop, daemon=True)
        self._thread.start()
        self.create_timer(2.0, self._report)

    def _capture_loop(self):
        next_due = time.monotonic()
        while not self._stop.is_set():
            if not self._source.paced_by_device:
                delay = next_due - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return
                next_due = max(next_due + self._period_s, time.monotonic() - self._period_s)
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
