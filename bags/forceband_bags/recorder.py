"""The ROS-free core of the recorder: serialized messages in, a rosbag2 directory (MCAP by default) out.

Why a core of its own: the node only subscribes and hands over raw CDR bytes; everything that decides
whether data survives (chunk flushing, fsync, error reporting, counts and first_sample_index gaps) lives
here and is tested without a ROS graph. Bags are written with `rosbags`, with full message definitions
embedded, so any rosbag2/MCAP reader decodes them without our packages.
"""
import dataclasses
import errno
import json
import os
import pathlib
import shutil
import tempfile
import threading
import time

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError

from forceband_bags.session import CUSTOM_DATA_KEY, SESSION_TOPIC, SessionMetadata
from forceband_bags.typestore import (COMPRESSED_IMAGE_TYPE, EMG_TYPE, FINGER_FORCES_TYPE, IMU_TYPE, STRING_TYPE,
                                      forceband_typestore)
from forceband_driver.schema import TOPIC_CAMERA, TOPIC_EMG, TOPIC_FINGERTIP_FORCE, TOPIC_IMU

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
RECORDING_CUSTOM_DATA_KEY = "forceband.recording"
MIN_FREE_BYTES = 64 * 2**20
"""Refuse to start with less free space than this: a recording that dies after a second helps nobody."""


STREAM_TOPIC_TYPES = {
    TOPIC_EMG: EMG_TYPE,
    TOPIC_IMU: IMU_TYPE,
    TOPIC_FINGERTIP_FORCE: FINGER_FORCES_TYPE,
    TOPIC_CAMERA: COMPRESSED_IMAGE_TYPE,
}
"""The topics a ForceBand session records by default and the type each one carries (the bag contract)."""


def default_bag_name(session: SessionMetadata, when_ns: int | None = None) -> str:
    """<user>_<kind>_<UTC date-time>, e.g. user03_calibration_20261214-013000: sortable and self-describing."""
    stamp = time.gmtime((time.time_ns() if when_ns is None else when_ns) / 1e9)
    return f"{session.user_id}_{session.session_kind}_{time.strftime('%Y%m%d-%H%M%S', stamp)}"


class RecorderError(RuntimeError):
    """The recording cannot go on (or start); the message says why and what to do."""


@dataclasses.dataclass
class SampleGap:
    """Samples between `expected` and `received` never arrived (or arrived twice when received < expected)."""

    topic: str
    expected: int
    received: int

    @property
    def missing(self) -> int:
        return self.received - self.expected


@dataclasses.dataclass
class TopicStats:
    topic: str
    msgtype: str
    count: int = 0
    samples: int = 0
    next_sample_index: int | None = None
    gaps: list = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict:
        return {"msgtype": self.msgtype, "count": self.count, "samples": self.samples,
                "gaps": [{"expected": g.expected, "received": g.received} for g in self.gaps]}


def _has_sample_index(typestore, msgtype: str) -> bool:
    """Block messages (EmgSamples, FingerForces) carry first_sample_index + num_samples: gaps are checkable."""
    fields = typestore.fielddefs.get(msgtype, ([], []))[1]
    names = {name for name, _ in fields}
    return {"first_sample_index", "num_samples"} <= names


def _os_error_advice(error: OSError) -> str:
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full: free space or record to another disk"
    if error.errno == errno.EFBIG:
        return "the file grew past the size limit of this filesystem/process"
    if error.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "the directory is not writable: choose another output directory"
    return error.strerror or str(error)


class BagRecorder:
    """Writes one session. Call open(), add_topic() per topic, write() per message, close().

    Durability: every `flush_period_s` the pending MCAP chunk is closed and handed to the OS (and, with
    `fsync`, to the disk), so a SIGKILL or power loss costs at most that long; `forceband bag repair`
    rebuilds the summary and metadata.yaml of such a bag from its chunks.
    """

    def __init__(self, path, session: SessionMetadata, storage: str = "mcap", flush_period_s: float = 1.0,
                 fsync: bool = False, clock=time.monotonic):
        if storage not in STORAGES:
            raise RecorderError(f"storage {storage!r} unknown: choose one of {', '.join(STORAGES)}")
        if not flush_period_s > 0:
            raise RecorderError(f"flush_period_s must be > 0 seconds, got {flush_period_s}")
        self.path = pathlib.Path(path)
        self.session = session
        self.storage = storage
        self.flush_period_s = float(flush_period_s)
        self.fsync = fsync
        self._clock = clock
        self._typestore = forceband_typestore()
        self._writer = None
        self._connections = {}
        self._stats = {}
        self._indexed_topics = set()
        self._lock = threading.Lock()
        self._last_flush = clock()
        self._failed = None

    # --- lifecycle -------------------------------------------------------------------------------
    def open(self, start_time_ns: int | None = None):
        """Creates the bag and writes the session metadata as its first message, flushed at once."""
        parent = self.path.parent.resolve()
        if self.path.exists():
            raise RecorderError(f"{self.path} exists already: rosbag2 never overwrites, choose a new path")
        if not parent.is_dir():
            raise RecorderError(f"output directory {parent} does not exist: create it or choose another")
        try:
            with tempfile.TemporaryFile(dir=parent):
                pass
        except OSError as error:
            raise RecorderError(f"cannot write in {parent}: {_os_error_advice(error)} ({error.strerror})") from error
        free = shutil.disk_usage(parent).free
        if free < MIN_FREE_BYTES:
            raise RecorderError(f"only {free / 2**20:.1f} MiB free on {parent}: free space or record elsewhere")
        writer = Writer(self.path, version=9, storage_plugin=STORAGES[self.storage])
        try:
            writer.open()
        except OSError as error:
            raise RecorderError(f"cannot create {self.path}: {_os_error_advice(error)} ({error})") from error
        except WriterError as error:
            raise RecorderError(f"cannot create {self.path}: {error}") from error
        self._writer = writer
        self.add_topic(SESSION_TOPIC, STRING_TYPE)
        message = self._typestore.types[STRING_TYPE](data=self.session.to_json())
        stamp = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self.write(SESSION_TOPIC, stamp, self._typestore.serialize_cdr(message, STRING_TYPE))
        self.flush()
        return self

    def add_topic(self, topic: str, msgtype: str, offered_qos_profiles=()):
        """Registers a topic; its full definition (from our typestore: Jazzy + forceband_msgs) is embedded."""
        if topic in self._connections:
            return
        if self._writer is None:
            raise RecorderError(f"open() the recording {self.path} before adding topics")
        if msgtype not in self._typestore.types:
            raise RecorderError(f"topic {topic}: message type {msgtype} is not in the Jazzy/forceband typestore")
        with self._lock:
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, typestore=self._typestore, offered_qos_profiles=list(offered_qos_profiles))
            self._stats[topic] = TopicStats(topic, msgtype)
            if _has_sample_index(self._typestore, msgtype):
                self._indexed_topics.add(topic)

    def write(self, topic: str, timestamp_ns: int, data: bytes):
        """Appends one serialized (CDR) message. Returns the gap it revealed in first_sample_index, if any."""
        if self._failed:
            raise RecorderError(self._failed)
        stats = self._stats.get(topic)
        if stats is None:
            raise RecorderError(f"topic {topic} was not added to the recording")
        gap = self._track_samples(stats, data) if topic in self._indexed_topics else None
        with self._lock:
            if self._writer is None:
                raise RecorderError(f"the recording {self.path} is not open (closed already?)")
            try:
                self._writer.write(self._connections[topic], int(timestamp_ns), data)
                stats.count += 1
                if self._clock() - self._last_flush >= self.flush_period_s:
                    self._flush_locked()
            except OSError as error:
                self._fail(error)
        return gap

    def flush(self):
        """Hands everything written so far to the OS (and to the disk with fsync)."""
        with self._lock:
            if self._writer is None:
                return
            try:
                self._flush_locked()
            except OSError as error:
                self._fail(error)

    def close(self) -> dict:
        """Completes the bag (summary, metadata.yaml with the session in custom_data); returns the report."""
        with self._lock:
            writer, self._writer = self._writer, None
        if writer is None:
            return self.report()
        writer.set_custom_data(CUSTOM_DATA_KEY, self.session.to_json())
        writer.set_custom_data(RECORDING_CUSTOM_DATA_KEY, json.dumps(self.report(), sort_keys=True))
        try:
            writer.close()
        except OSError as error:
            writer.abort()
            raise RecorderError(
                f"could not finish {self.path}: {_os_error_advice(error)}; data up to the last flushed chunk "
                f"is on disk — run `forceband bag repair {self.path}` once space is available") from error
        if self._failed:
            raise RecorderError(self._failed)
        return self.report()

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    # --- reporting -------------------------------------------------------------------------------
    def report(self) -> dict:
        """Per-topic message counts, samples and first_sample_index gaps (JSON-ready)."""
        return {topic: stats.to_dict() for topic, stats in self._stats.items()}

    def counts(self) -> dict:
        return {topic: stats.count for topic, stats in self._stats.items()}

    # --- internals -------------------------------------------------------------------------------
    def _track_samples(self, stats: TopicStats, data: bytes):
        message = self._typestore.deserialize_cdr(data, stats.msgtype)
        first, count = int(message.first_sample_index), int(message.num_samples)
        gap = None
        if stats.next_sample_index is not None and first != stats.next_sample_index:
            gap = SampleGap(stats.topic, stats.next_sample_index, first)
            stats.gaps.append(gap)
        stats.next_sample_index = first + count
        stats.samples += count
        return gap

    def _flush_locked(self):
        storage = self._writer.storage
        if self.storage == "mcap":
            if storage.chunk.msgs:
                storage.close_chunk()
            storage.bio.flush()
            if self.fsync:
                os.fsync(storage.bio.fileno())
        else:
            storage.conn.commit()
        self._last_flush = self._clock()

    def _fail(self, error: OSError):
        self._failed = (f"recording to {self.path} stopped: {_os_error_advice(error)} ({error}); data up to the "
                        f"last flushed chunk is on disk — `forceband bag repair {self.path}` recovers it")
        raise RecorderError(self._failed) from error
