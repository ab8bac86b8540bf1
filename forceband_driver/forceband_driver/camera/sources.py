"""Frame sources. Each has read() -> RGB uint8 (H, W, 3) or None when a file ends, close(), and
`paced_by_device`: a V4L2 camera delivers frames at its own rate, a file or the synthetic subject must be
paced by the caller."""
import pathlib

import cv2
import numpy as np

from forceband_driver.schema import SAMPLE_RATE_HZ


class CameraError(RuntimeError):
    """The camera or file cannot deliver frames; the message says what to check."""


def encode_jpeg(rgb: np.ndarray, quality: int = 85) -> bytes:
    """RGB uint8 (H, W, 3) -> JPEG bytes (what CompressedImage format "jpeg" carries)."""
    if not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality must be 1..100, got {quality}")
    ok, encoded = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise CameraError("OpenCV could not JPEG-encode the frame")
    return encoded.tobytes()


class V4l2Source:
    """A V4L2 camera (/dev/videoN) through OpenCV."""

    paced_by_device = True

    def __init__(self, device: str, width: int, height: int, fps: float):
        self.device = device
        if not pathlib.Path(device).exists():
            raise CameraError(f"no camera at {device}: plug it in or check `ls /dev/video*`")
        self._capture = cv2.VideoCapture(device, cv2.CAP_V4L2)
        if not self._capture.isOpened():
            raise CameraError(f"cannot open {device} (busy, or not a V4L2 capture device?)")
        self._capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        self._capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._capture.set(cv2.CAP_PROP_FPS, fps)

    def read(self):
        ok, bgr = self._capture.read()
        if not ok:
            raise CameraError(f"{self.device} stopped delivering frames (unplugged?)")
        return bgr[:, :, ::-1]

    def close(self):
        self._capture.release()


class VideoFileSource:
    """A video file played at its own frame rate (or `fps` when the file has none), optionally looping."""

    paced_by_device = False

    def __init__(self, path: str, fps: float, loop: bool = True):
        self.path = pathlib.Path(path)
        if not self.path.is_file():
            raise CameraError(f"video file {self.path} does not exist")
        self._capture = cv2.VideoCapture(str(self.path))
        if not self._capture.isOpened():
            raise CameraError(f"OpenCV cannot decode {self.path}: is it a video file?")
        self.fps = self._capture.get(cv2.CAP_PROP_FPS) or fps
        self.loop = loop

    def read(self):
        ok, bgr = self._capture.read()
        if not ok and self.loop:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self._capture.read()
        return bgr[:, :, ::-1] if ok else None

    def close(self):
        self._capture.release()


class SyntheticSource:
    """The synthetic subject's egocentric view of its endless scripted activity (SubjectStream): with the
    emulators' user and seed it shows the same activity, though not frame-locked to their epoch."""

    paced_by_device = False

    def __init__(self, width: int, height: int, fps: float, user_index: int = 0, seed: int = 0):
        from forceband_driver.subject import SubjectStream, UserProfile

        self.width, self.height, self.fps = int(width), int(height), float(fps)
        self._stream = SubjectStream(UserProfile.from_seed(user_index, seed), seed=seed)
        self._samples_per_frame = SAMPLE_RATE_HZ / self.fps
        self._frames = 0
        self._samples_read = 0

    def read(self):
        from forceband_driver.subject import render_frame

        target = int(round((self._frames + 1) * self._samples_per_frame))
        block = self._stream.read(max(1, target - self._samples_read))
        self._samples_read += len(block.force_n)
        self._frames += 1
        return render_frame(block, len(block.force_n) - 1, width=self.width, height=self.height)

    def close(self):
        pass


def open_source(source: str, width: int = 640, height: int = 480, fps: float = 30.0, loop: bool = True,
                user_index: int = 0, seed: int = 0):
    """"synthetic", a V4L2 device path (/dev/videoN) or a video file path."""
    if source == "synthetic":
        return SyntheticSource(width, height, fps, user_index, seed)
    if source.startswith("/dev/"):
        return V4l2Source(source, width, height, fps)
    return VideoFileSource(source, fps, loop)
