"""`forceband label IN_BAG OUT_BAG --model CKPT`: force labels for a demonstration recorded without
fingertip sensors.

The input bag is only read. Every message is copied in order into a new bag, and beside each
/forceband/emg block goes one /forceband/finger_forces block with the same header stamp,
first_sample_index and sample count: every EMG sample gets an estimate. It streams: messages flow
through once, IMU samples are matched to EMG sample times as the dataset reader does (nearest within
one sample period, else the last one held), preprocessing carries its filter state, and the
overlapping-window blend (estimator.OverlapBlender) finalises forces a few windows behind the reader,
so memory stays bounded for any recording length.
"""
import collections
import json
import pathlib
import shutil
from dataclasses import dataclass

import numpy as np

from forceband_driver.schema import TOPIC_EMG, TOPIC_FINGER_FORCES_ESTIMATED, TOPIC_IMU

from forceband_emg2force.checkpoint import ForceModel
from forceband_emg2force.estimator import OverlapBlender
from forceband_emg2force.preprocessing import StreamState

LABEL_CUSTOM_DATA_KEY = "forceband.emg2force_labels"
IMU_DECODE_CHUNK = 512
CHUNK_SAMPLES = 250
"""EMG is preprocessed in runs of about one second: one numpy pass instead of one per 10-sample block."""


class LabelError(RuntimeError):
    """A labeling request that cannot be carried out as given; the message says what to do."""


@dataclass
class _EmgBlock:
    log_time_ns: int
    stamp_ns: int
    first_sample_index: int
    sample_rate: float
    samples: np.ndarray  # (n, C) uV


class _ImuTrack:
    """IMU samples in arrival order, decoded in chunks (vectorised) and trimmed once consumed."""

    def __init__(self):
        self._raw = []
        self.stamps = np.empty(0, np.int64)
        self.values = np.empty((0, 10), np.float32)

    def add(self, raw: bytes):
        self._raw.append(raw)
        if len(self._raw) >= IMU_DECODE_CHUNK:
            self.decode()

    def decode(self):
        if not self._raw:
            return
        from forceband_bags.messages import decode_imu_samples

        stamps, values = decode_imu_samples(self._raw)
        self._raw = []
        self.stamps = np.concatenate([self.stamps, stamps.astype(np.int64)])
        self.values = np.concatenate([self.values, values])

    @property
    def latest_stamp(self):
        if self._raw:
            self.decode()
        return int(self.stamps[-1]) if self.stamps.size else None

    def for_times(self, times_ns: np.ndarray, tolerance_ns: float, fallback: np.ndarray) -> np.ndarray:
        """(10, n): nearest IMU sample within tolerance, else the last matched value held."""
        from forceband_bags.dataset import match_nearest

        self.decode()
        if not self.stamps.size:
            return np.repeat(fallback[:, None], times_ns.size, axis=1)
        matched, present = match_nearest(times_ns.astype(np.float64), self.stamps.astype(np.float64),
                                          self.values, tolerance_ns)
        if not present.all():
            index = np.where(present, np.arange(present.size), -1)
            np.maximum.accumulate(index, out=index)
            held = np.where(index[:, None] >= 0, matched[np.maximum(index, 0)], fallback[None, :])
            matched = held
        keep = max(0, int(np.searchsorted(self.stamps, times_ns[-1] - 2 * tolerance_ns)) - 1)
        self.stamps, self.values = self.stamps[keep:], self.values[keep:]
        return matched.T.astype(np.float32)


class StreamLabeler:
    """EMG blocks and IMU samples in log order -> (log_time_ns, FingerForces CDR) messages."""

    def __init__(self, model: ForceModel, hop: int = None, batch_windows: int = 8):
        self.model = model
        self.hop = hop
        self.batch_windows = batch_windows
        self.imu = _ImuTrack()
        self._waiting = collections.deque()   # EMG blocks waiting for IMU to catch up
        self._ready = []                       # EMG blocks whose IMU is in, batched for preprocessing
        self._unlabeled = collections.deque()  # processed EMG blocks waiting for their forces
        self._forces = np.zeros((0, 5), np.float32)
        self._fallback_imu = np.asarray(model.preprocessor.stats.imu_mean, np.float32)
        self._start_stream()
        self.blocks = 0
        self.samples = 0
        self.gaps = 0

    def _start_stream(self):
        self._blender = OverlapBlender(self.model, self.hop, self.batch_windows)
        self._state = StreamState()
        self._expected_index = None
        self._last_raw = None

    def add_imu(self, raw: bytes):
        self.imu.add(raw)

    def add_emg(self, log_time_ns: int, raw: bytes) -> list:
        from forceband_bags.messages import decode_block
        from forceband_bags.typestore import EMG_TYPE

        stamp, first, rate, samples, names = decode_block(raw, EMG_TYPE)
        self.model.check_channels(names)
        self._waiting.append(_EmgBlock(log_time_ns, stamp, first, rate, samples))
        latest_imu = self.imu.latest_stamp
        while self._waiting:
            block = self._waiting[0]
            end_ns = block.stamp_ns + (block.samples.shape[0] - 1) * 1e9 / block.sample_rate
            if latest_imu is not None and latest_imu < end_ns and len(self._waiting) < 64:
                break
            self._ready.append(self._waiting.popleft())
        if sum(b.samples.shape[0] for b in self._ready) >= CHUNK_SAMPLES:
            return self._process_ready()
        return []

    def finish(self) -> list:
        self._ready += self._waiting
        self._waiting.clear()
        return self._process_ready() + self._collect(self._blender.finish())

    def _process_ready(self) -> list:
        """Preprocess the ready blocks in runs of consecutive sample indices (one numpy pass per run)."""
        out = []
        while self._ready:
            run = [self._ready.pop(0)]
            while self._ready and self._ready[0].first_sample_index == \
                    run[-1].first_sample_index + run[-1].samples.shape[0]:
                run.append(self._ready.pop(0))
            out += self._process_run(run)
        return out

    def _process_run(self, run) -> list:
        out = []
        first_index = run[0].first_sample_index
        if self._expected_index is not None and first_index != self._expected_index:
            missing = first_index - self._expected_index
            self.gaps += 1
            if 0 < missing < self.model.window and self._last_raw is not None:
                # Hold the last sample through the gap so later samples keep their place on the grid;
                # the held samples get forces computed but are not written (no EMG message has them).
                filler = np.repeat(self._last_raw[None], missing, axis=0)
                self._unlabeled.append(("skip", missing))
                out += self._collect(self._feed(filler, np.repeat(self._fallback_imu[:, None], missing, axis=1)))
            else:
                out += self._collect(self._blender.finish())
                self._start_stream()
        samples = np.concatenate([b.samples for b in run])
        times = np.concatenate([b.stamp_ns + np.round(np.arange(b.samples.shape[0]) * 1e9 / b.sample_rate)
                                .astype(np.int64) for b in run])
        imu = self.imu.for_times(times, 1e9 / run[0].sample_rate, self._fallback_imu)
        self._unlabeled.extend(("write", b) for b in run)
        out += self._collect(self._feed(samples, imu))
        self._expected_index = first_index + samples.shape[0]
        self._last_raw = samples[-1].copy()
        return out

    def _feed(self, samples: np.ndarray, imu: np.ndarray) -> list:
        x = self.model.preprocessor.process(samples.T, imu, self._state)
        return self._blender.push(x)

    def _collect(self, force_parts) -> list:
        from forceband_bags.messages import encode_force_block

        for part in force_parts:
            self._forces = np.concatenate([self._forces, part.T])
        out = []
        while self._unlabeled:
            what, item = self._unlabeled[0]
            needed = item if what == "skip" else item.samples.shape[0]
            if self._forces.shape[0] < needed:
                break
            self._unlabeled.popleft()
            forces, self._forces = self._forces[:needed], self._forces[needed:]
            if what == "write":
                out.append((item.log_time_ns, encode_force_block(item.stamp_ns, item.first_sample_index, forces,
                                                                 item.sample_rate)))
                self.blocks += 1
                self.samples += needed
        return out


def label_bag(in_bag, out_bag, model: ForceModel, hop: int = None, progress: bool = True) -> dict:
    """Write OUT_BAG = IN_BAG + /forceband/finger_forces; returns a summary dict."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from tqdm import tqdm

    from forceband_bags.dataset import custom_data
    from forceband_bags.repair import damage_reason
    from forceband_bags.typestore import FINGER_FORCES_TYPE, forceband_typestore

    in_bag, out_bag = pathlib.Path(in_bag), pathlib.Path(out_bag)
    if not (in_bag / "metadata.yaml").is_file():
        reason = damage_reason(in_bag) if in_bag.is_dir() else f"{in_bag} is not a rosbag2 directory"
        raise LabelError(f"{reason or 'no metadata.yaml'}; if the recorder was killed run "
                         f"`forceband bag repair {in_bag}` first")
    if out_bag.exists():
        raise LabelError(f"{out_bag} already exists: choose a new output path (the input is never overwritten)")
    if out_bag.resolve() == in_bag.resolve():
        raise LabelError("OUT_BAG must differ from IN_BAG: the input bag is never modified")
    labeler = StreamLabeler(model, hop)
    with Reader(in_bag) as reader:
        topics = {c.topic for c in reader.connections}
        if TOPIC_FINGER_FORCES_ESTIMATED in topics:
            raise LabelError(f"{in_bag} already has {TOPIC_FINGER_FORCES_ESTIMATED}: it is labeled already")
        if TOPIC_EMG not in topics:
            raise LabelError(f"{in_bag} has no {TOPIC_EMG}: nothing to label (topics: {sorted(topics)})")
        writer = Writer(out_bag, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        completed = False
        try:
            copies = {}
            for connection in reader.connections:
                copies[connection.id] = writer.add_connection(
                    connection.topic, connection.msgtype, msgdef=connection.msgdef.data, rihs01=connection.digest,
                    serialization_format=connection.ext.serialization_format,
                    offered_qos_profiles=connection.ext.offered_qos_profiles)
            labels = writer.add_connection(TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE,
                                           typestore=forceband_typestore())
            total = sum(c.msgcount for c in reader.connections)
            for connection, log_time, raw in tqdm(reader.messages(), total=total, disable=not progress,
                                                  desc="label", unit="msg", unit_scale=True, leave=False):
                writer.write(copies[connection.id], log_time, raw)
                if connection.topic == TOPIC_IMU:
                    labeler.add_imu(raw)
                elif connection.topic == TOPIC_EMG:
                    for label_time, data in labeler.add_emg(log_time, raw):
                        writer.write(labels, label_time, data)
            for label_time, data in labeler.finish():
                writer.write(labels, label_time, data)
            for key, value in custom_data(in_bag).items():
                writer.set_custom_data(key, value)
            summary = {"model_kind": model.kind, "channels": list(model.channel_names), "blocks": labeler.blocks,
                       "samples": labeler.samples, "gaps": labeler.gaps, "source": str(in_bag),
                       "history": model.history}
            writer.set_custom_data(LABEL_CUSTOM_DATA_KEY, json.dumps(summary, sort_keys=True))
            completed = True
        finally:
            writer.close()
            if not completed:
                shutil.rmtree(out_bag, ignore_errors=True)  # never leave half a labeled bag behind
    return summary
