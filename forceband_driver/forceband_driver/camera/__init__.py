"""Camera frames without ROS: sources (V4L2 device through OpenCV, a video file, or the synthetic
subject's egocentric render) and JPEG encoding for sensor_msgs/CompressedImage."""
from forceband_driver.camera.sources import (CameraError, SyntheticSource, V4l2Source, VideoFileSource,
                                             encode_jpeg, open_source)

__all__ = ["CameraError", "SyntheticSource", "V4l2Source", "VideoFileSource", "encode_jpeg", "open_source"]
