"""Demonstration bags for retargeting: video, hand keypoints, object poses and (once labeled) finger forces.

`read_demo` reads what `forceband_retarget` needs from one bag, every stream in its own time base (header
stamps, sorted): the camera frames (JPEG, decoded on demand), the aligned depth frames when the camera had
depth, /forceband/hand_keypoints, /forceband/object_poses and /forceband/finger_forces (EMG2Force's labels,
written by `forceband label`; None while the bag is not labeled). Bag access, damage handling and the session
metadata are the dataset reader's (forceband_bags.dataset), so a killed recording is refused (or salvaged with
recover=True) exactly as there.
"""
import dataclasses
import pathlib

import numpy as np

from forceband_bags import messages
from forceband_bags.dataset import DatasetError, _blocks_to_grid, _metadata_text, _read_topics, read_metadata
from forceband_bags.session import SESSION_TOPIC
from forceband_driver.schema import (FINGERS, TOPIC_CAMERA, TOPIC_CAMERA_DEPTH, TOPIC_FINGER_FORCES_ESTIMATED,
                                     TOPIC_HAND_KEYPOINTS, TOPIC_OBJECT_POSES, grip_force)


TRUTH_SUFFIX = ".truth.npz"


def without_truth_files(paths) -> list:
    """The paths that are not truth files: `demos/*` names each bag and the .truth.npz beside it."""
    return [path for path in paths if not str(path).endswith(TRUTH_SUFFIX)]


def truth_path(bag) -> pathlib.Path:
    """demos/<name>/ -> demos/<name>.truth.npz: the simulator's truth beside a bag (outside it, so nothing that
    reads the bag as a recording can mistake it for data a session records). `forceband label` carries it along."""
    bag = pathlib.Path(bag)
    return bag.parent / f"{bag.name}{TRUTH_SUFFIX}"


@dataclasses.dataclass
class VideoFrames:
    """Camera frames in stamp order; JPEG bytes kept, decoded one at a time (an episode is hundreds)."""

    stamps_ns: np.ndarray  # (F,) int64
    jpeg: list  # F x bytes

    def __len__(self) -> int:
        return len(self.jpeg)

    def decode(self, index: int) -> np.ndarray:
        """Frame `index` as RGB uint8 (H, W, 3)."""
        import cv2

        bgr = cv2.imdecode(np.frombuffer(self.jpeg[index], np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"camera frame {index} (stamp {int(self.stamps_ns[index])} ns) is not a decodable JPEG")
        return bgr[:, :, ::-1].copy()


@dataclasses.dataclass
class DepthFrames:
    """Aligned depth frames (32FC1, metres) in stamp order, decoded on demand."""

    stamps_ns: np.ndarray  # (F,) int64
    raw: list  # F x serialized sensor_msgs/Image

    def __len__(self) -> int:
        return len(self.raw)

    def decode(self, index: int) -> np.ndarray:
        """Depth frame `index` as float32 (H, W) metres."""
        return messages.decode_depth_image(self.raw[index])[1]


@dataclasses.dataclass
class HandKeypointTrack:
    """One row per HandKeypoints message (one hand of one frame), stamp order. Invalid rows are NaN."""

    stamps_ns: np.ndarray  # (F,) int64
    points: np.ndarray  # (F, 21, 3) float32, metres in frame_id, HAND_LANDMARKS order
    confidence: np.ndarray  # (F, 21) float32
    hand: np.ndarray  # (F,) uint8, HandKeypoints.HAND_LEFT / HAND_RIGHT
    valid: np.ndarray  # (F,) bool
    frame_id: str
    source: str


@dataclasses.dataclass
class ObjectPoseTrack:
    """One row per ObjectPoses message, stamp order; an object missing from a message is NaN, confidence 0."""

    stamps_ns: np.ndarray  # (F,) int64
    poses: dict  # name -> (F, 4, 4) float64 in frame_id
    confidence: dict  # name -> (F,) float32
    frame_id: str
    source: str


@dataclasses.dataclass
class FingerForceTrack:
    """EMG2Force's per-finger force at 250 Hz (sample stamps), FINGERS order."""

    stamps_ns: np.ndarray  # (N,) int64
    force: np.ndarray  # (N, 5) float32 newtons

    @property
    def grip_force_n(self) -> np.ndarray:
        """f = mean(thumb, index): the grip force channel of the tokens and actions."""
        return grip_force(self.force)


@dataclasses.dataclass
class DemoRecording:
    path: pathlib.Path
    session: dict
    frames: VideoFrames
    depth: DepthFrames | None
    hand_keypoints: HandKeypointTrack | None
    object_poses: ObjectPoseTrack | None
    finger_forces: FingerForceTrack | None


def _sorted_by_stamp(raw_messages):
    stamps = messages.header_stamps_ns(raw_messages)
    order = np.argsort(stamps, kind="stable")
    return stamps[order], [raw_messages[i] for i in order]


def _single(values, what, topic, bag):
    distinct = sorted(set(values))
    if len(distinct) > 1:
        raise DatasetError(f"{bag}: {topic} mixes {what}s {distinct}; split the recording or re-run the tracker")
    return distinct[0] if distinct else ""


def _hand_keypoints(raw, bag) -> HandKeypointTrack:
    _, raw = _sorted_by_stamp(raw)
    decoded = messages.decode_hand_keypoints(raw)
    points = decoded["points"]
    points[~decoded["valid"]] = np.nan
    return HandKeypointTrack(stamps_ns=decoded["stamps_ns"], points=points, confidence=decoded["confidence"],
                             hand=decoded["hand"], valid=decoded["valid"],
                             frame_id=_single(decoded["frame_ids"], "frame id", TOPIC_HAND_KEYPOINTS, bag),
                             source=_single(decoded["sources"], "source", TOPIC_HAND_KEYPOINTS, bag))


def _object_poses(raw, bag) -> ObjectPoseTrack:
    _, raw = _sorted_by_stamp(raw)
    decoded = [messages.decode_object_poses(message) for message in raw]
    names = list(dict.fromkeys(name for _, _, _, objects in decoded for name in objects))
    count = len(decoded)
    poses = {name: np.full((count, 4, 4), np.nan) for name in names}
    confidence = {name: np.zeros(count, np.float32) for name in names}
    for row, (_, _, _, objects) in enumerate(decoded):
        for name, (pose, score) in objects.items():
            poses[name][row], confidence[name][row] = pose, score
    return ObjectPoseTrack(stamps_ns=np.array([d[0] for d in decoded], np.int64), poses=poses,
                           confidence=confidence,
                           frame_id=_single([d[1] for d in decoded], "frame id", TOPIC_OBJECT_POSES, bag),
                           source=_single([d[2] for d in decoded], "source", TOPIC_OBJECT_POSES, bag))


def _finger_forces(msgtype, raw) -> FingerForceTrack:
    _, values, present, times, _, _ = _blocks_to_grid(raw, msgtype, TOPIC_FINGER_FORCES_ESTIMATED)
    if values.shape[1] != len(FINGERS):
        raise DatasetError(f"{TOPIC_FINGER_FORCES_ESTIMATED} carries {values.shape[1]} forces per sample, "
                           f"expected {len(FINGERS)} ({', '.join(FINGERS)})")
    return FingerForceTrack(stamps_ns=times[present], force=values[present])


def read_demo(bag_path, recover: bool = False) -> DemoRecording:
    """One demonstration bag -> DemoRecording. Streams the bag lacks are None (frames: empty); a bag whose
    recorder was killed raises BagDamagedError unless recover=True (then everything up to its last chunk)."""
    bag = pathlib.Path(bag_path)
    if not bag.exists():
        raise DatasetError(f"{bag} does not exist: pass a demonstration bag directory")
    wanted = {TOPIC_CAMERA, TOPIC_CAMERA_DEPTH, TOPIC_HAND_KEYPOINTS, TOPIC_OBJECT_POSES,
              TOPIC_FINGER_FORCES_ESTIMATED, SESSION_TOPIC}
    streams, custom = _read_topics(bag, wanted, recover)
    raw = {topic: list(found[1]) for topic, found in streams.items() if found[1]}
    session = read_metadata(_metadata_text(custom, raw.get(SESSION_TOPIC, [])), bag)
    frame_stamps, jpegs = _sorted_by_stamp(raw.get(TOPIC_CAMERA, []))
    frames = VideoFrames(frame_stamps, [messages.decode_compressed_image(m)[1] for m in jpegs])
    depth = DepthFrames(*_sorted_by_stamp(raw[TOPIC_CAMERA_DEPTH])) if TOPIC_CAMERA_DEPTH in raw else None
    return DemoRecording(
        path=bag, session=session, frames=frames, depth=depth,
        hand_keypoints=_hand_keypoints(raw[TOPIC_HAND_KEYPOINTS], bag) if TOPIC_HAND_KEYPOINTS in raw else None,
        object_poses=_object_poses(raw[TOPIC_OBJECT_POSES], bag) if TOPIC_OBJECT_POSES in raw else None,
        finger_forces=(_finger_forces(streams[TOPIC_FINGER_FORCES_ESTIMATED][0], raw[TOPIC_FINGER_FORCES_ESTIMATED])
                       if TOPIC_FINGER_FORCES_ESTIMATED in raw else None))

