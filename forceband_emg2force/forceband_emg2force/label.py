"""`forceband label IN_BAG OUT_BAG --model CKPT`: force labels for a demonstration recorded without
fingertip sensors.

The input bag is only read, and its messages are never re-serialised: its storage files are copied
byte for byte (in a background thread, while the labels are computed). Beside each /forceband/emg
block goes one /forceband/finger_forces block with the same header stamp, first_sample_index and
sample count (and the EMG message's log time): every EMG sample gets an estimate, except in a block
with a NaN or infinite sample, which is left out as a gap and counted in the summary. For a bag of one
indexed MCAP file (what the recorder and the simulator write) the labels are appended to the copy as
chunks of their own after the original data section (forceband_bags.mcap_append), so the labeled
bag is still one file that iterates in log-time order. Other bags (sqlite3, split or unindexed MCAP,
rosbag2 compression) get the labels as one more storage file of the same format and compression,
listed in metadata.yaml as rosbag2 does for a split bag; readers that go file by file (rosbags'
Reader) then see the labels after the original messages. Either way metadata.yaml keeps the input's
custom_data and adds the labeling summary under LABEL_CUSTOM_DATA_KEY.

Only /forceband/emg and /forceband/imu are read: chunk by chunk through the MCAP message index
(forceband_bags.mcap_index) with the vectorised decoders, or through rosbags for bags that have no
index (sqlite3, unindexed MCAP) in batches of messages. Either way the same StreamLabeler sees the
messages in log order: IMU samples are matched to EMG sample times as the dataset reader does
(nearest within one sample period, else the last one held), preprocessing carries its filter state,
and the overlapping-window blend (estimator.OverlapBlender) finalises forces a few windows behind the
reader, so memory stays bounded for any recording length and the labels do not depend on how the
stream was cut into batches.

Everything is built in a hidden directory beside OUT_BAG and renamed into place at the end: a failed
or killed run never leaves an OUT_BAG behind.
"""
import collections
import copy
import json
import os
import pathlib
import shutil
import tempfile
import threading
from dataclasses import dataclass

import numpy as np

from forceband_driver.schema import TOPIC_EMG, TOPIC_FINGER_FORCES_ESTIMATED, TOPIC_IMU

from forceband_emg2force.checkpoint import ForceModel
from forceband_emg2force.estimator import OverlapBlender

LABEL_CUSTOM_DATA_KEY = "forceband.emg2force_labels"
LABELS_FILE_STEM = "emg2force_labels"
CHUNK_SAMPLES = 250
"""EMG is preprocessed in runs of at least about one second: one numpy pass instead of one per block."""
DEFAULT_HOP_FRACTION = 0.8
"""Windows 4 s apart (1 s of cross-fade) by default: measured (pre-trained model, two held-out simulated
users) 0.4 % more MAE than the 2.5-s hop of evaluation for 37 % less model time (no overlap: 1.8 % more)."""
BATCH_WINDOWS = 16
"""Model windows per forward pass (on a CPU the cost per window hardly depends on the batch size)."""
IMU_WAIT_S = 2.5
"""How far the EMG stream may run ahead of a block before the block is labeled without waiting any
longer for its IMU samples (an IMU stream that stalled or ended early)."""
READ_BATCH_MESSAGES = 4096
"""Messages per batch on the rosbags path (bags without an MCAP index)."""
PARTIAL_PREFIX = "."
PARTIAL_SUFFIX = ".labeling-"


class LabelError(RuntimeError):
    """A labeling request that cannot be carried out as given; the message says what to do."""


@dataclass
class EmgBlocks:
    """Consecutive EmgSamples messages (in log order) as arrays; samples is (sum(counts), C) uV."""

    log_times: np.ndarray
    stamps: np.ndarray
    firsts: np.ndarray
    counts: np.ndarray
    samples: np.ndarray
    sample_rate: float
    channel_names: tuple

    def __len__(self) -> int:
        return self.stamps.size

    @property
    def num_samples(self) -> int:
        return self.samples.shape[0]

    def end_times_ns(self) -> np.ndarray:
        return self.stamps + (self.counts - 1) * 1e9 / self.sample_rate

    def sample_times_ns(self) -> np.ndarray:
        """Each sample's host time: its block's stamp + i / sample_rate (the dataset reader's rule)."""
        block_starts = np.cumsum(self.counts) - self.counts
        within = np.arange(self.num_samples) - np.repeat(block_starts, self.counts)
        return np.repeat(self.stamps, self.counts) + np.round(within * 1e9 / self.sample_rate).astype(np.int64)

    def split(self, blocks: int):
        """(the first `blocks` blocks, the rest)."""
        cut = int(self.counts[:blocks].sum())
        head = EmgBlocks(self.log_times[:blocks], self.stamps[:blocks], self.firsts[:blocks], self.counts[:blocks],
                         self.samples[:cut], self.sample_rate, self.channel_names)
        tail = EmgBlocks(self.log_times[blocks:], self.stamps[blocks:], self.firsts[blocks:], self.counts[blocks:],
                         self.samples[cut:], self.sample_rate, self.channel_names)
        return head, tail

    @staticmethod
    def join(parts):
        parts = [p for p in parts if len(p)]
        if len(parts) == 1:
            return parts[0]
        return EmgBlocks(*(np.concatenate([getattr(p, name) for p in parts])
                           for name in ("log_times", "stamps", "firsts", "counts", "samples")),
                         parts[0].sample_rate, parts[0].channel_names)

    def same_stream(self, other) -> bool:
        return self.sample_rate == other.sample_rate and self.channel_names == other.channel_names

    def finite(self):
        """(the blocks whose samples are all finite, how many blocks were not)."""
        starts = np.cumsum(self.counts) - self.counts
        good = np.logical_and.reduceat(np.isfinite(self.samples).all(axis=1), starts)
        if good.all():
            return self, 0
        rows = np.repeat(good, self.counts)
        return EmgBlocks(self.log_times[good], self.stamps[good], self.firsts[good], self.counts[good],
                         self.samples[rows], self.sample_rate, self.channel_names), int((~good).sum())


@dataclass
class LabeledBlocks:
    """Forces (sum(counts), 5) for the blocks of `emg`, ready to be encoded one message per block."""

    emg: EmgBlocks
    forces: np.ndarray


class _ImuTrack:
    """IMU samples in arrival order, trimmed once consumed."""

    def __init__(self):
        self.stamps = np.empty(0, np.int64)
        self.values = np.empty((0, 10), np.float32)

    def add(self, stamps: np.ndarray, values: np.ndarray):
        if stamps.size:
            self.stamps = np.concatenate([self.stamps, stamps.astype(np.int64)])
            self.values = np.concatenate([self.values, values.astype(np.float32)])

    @property
    def latest_stamp(self):
        return int(self.stamps[-1]) if self.stamps.size else None

    def for_times(self, times_ns: np.ndarray, tolerance_ns: float, fallback: np.ndarray) -> np.ndarray:
        """(10, n): nearest IMU sample within tolerance, else the last matched value held."""
        from forceband_bags.dataset import match_nearest

        if not self.stamps.size:
            return np.repeat(fallback[:, None], times_ns.size, axis=1)
        matched, present = match_nearest(times_ns.astype(np.float64), self.stamps.astype(np.float64),
                                          self.values, tolerance_ns)
        if not present.all():
            index = np.where(present, np.arange(present.size), -1)
            np.maximum.accumulate(index, out=index)
            matched = np.where(index[:, None] >= 0, matched[np.maximum(index, 0)], fallback[None, :])
        keep = max(0, int(np.searchsorted(self.stamps, times_ns[-1] - 2 * tolerance_ns)) - 1)
        self.stamps, self.values = self.stamps[keep:], self.values[keep:]
        return matched.T.astype(np.float32)


class StreamLabeler:
    """IMU samples and EMG blocks in log order (any batching) -> LabeledBlocks in EMG order."""

    def __init__(self, model: ForceModel, hop: int = None, batch_windows: int = BATCH_WINDOWS,
                 background: bool = True):
        self.model = model
        self.hop = hop
        self.batch_windows = batch_windows
        self.background = background
        self.imu = _ImuTrack()
        self._waiting = None                   # EMG blocks waiting for IMU to catch up (EmgBlocks)
        self._ready = []                       # EMG blocks whose IMU is in, batched for preprocessing
        self._unlabeled = collections.deque()  # processed EMG runs (or held gap samples) waiting for forces
        self._forces = np.zeros((0, 5), np.float32)
        self._fallback_imu = np.asarray(model.preprocessor.stats.imu_mean, np.float32)
        self._start_stream()
        self.blocks = 0
        self.samples = 0
        self.gaps = 0
        self.non_finite_emg_blocks = 0
        self.non_finite_imu_samples = 0

    def _start_stream(self):
        from forceband_emg2force.preprocessing import StreamState

        self._blender = OverlapBlender(self.model, self.hop, self.batch_windows, self.background)
        self._state = StreamState()
        self._expected_index = None
        self._last_raw = None

    def add(self, imu_stamps: np.ndarray, imu_values: np.ndarray, emg) -> list:
        """One batch: the IMU samples and EMG blocks (EmgBlocks or None) logged in the same stretch.
        Non-finite input is counted and left out: an IMU sample as if it had not arrived, an EMG block
        whole, so it reads as a gap and gets no labels (as in the live estimator)."""
        finite_imu = np.isfinite(imu_values).all(axis=1)
        if not finite_imu.all():
            self.non_finite_imu_samples += int((~finite_imu).sum())
            imu_stamps, imu_values = imu_stamps[finite_imu], imu_values[finite_imu]
        self.imu.add(imu_stamps, imu_values)
        if emg is not None and len(emg):
            self.model.check_channels(emg.channel_names)
            self.model.check_rate(emg.sample_rate)
            emg, dropped = emg.finite()
            self.non_finite_emg_blocks += dropped
            if len(emg):
                self._hold(emg)
        self._release_waiting()
        if sum(b.num_samples for b in self._ready) >= CHUNK_SAMPLES:
            return self._process_ready()
        return []

    def _hold(self, emg: EmgBlocks):
        """Queue EMG blocks until their IMU is in; a change of stream releases what was waiting."""
        if self._waiting is not None and not self._waiting.same_stream(emg):
            self._ready.append(self._waiting)
            self._waiting = None
        self._waiting = emg if self._waiting is None else EmgBlocks.join([self._waiting, emg])

    def finish(self) -> list:
        if self._waiting is not None:
            self._ready.append(self._waiting)
            self._waiting = None
        return self._process_ready() + self._collect(self._blender.finish())

    def _release_waiting(self):
        """Blocks become ready once an IMU sample at or after their last sample is in (so the nearest
        match cannot change any more), or when the EMG has run IMU_WAIT_S ahead of them."""
        waiting = self._waiting
        if waiting is None:
            return
        latest_imu = self.imu.latest_stamp
        ends = waiting.end_times_ns()
        if latest_imu is None:
            done = np.ones(len(waiting), bool)
        else:
            done = (ends <= latest_imu) | (waiting.stamps[-1] - ends >= IMU_WAIT_S * 1e9)
        pending = np.flatnonzero(~done)
        count = int(pending[0]) if pending.size else len(waiting)
        if count:
            ready, rest = waiting.split(count)
            self._ready.append(ready)
            self._waiting = rest if len(rest) else None

    def _process_ready(self) -> list:
        """Preprocess the ready blocks in runs of consecutive sample indices (one numpy pass per run)."""
        out = []
        for blocks in self._ready:
            breaks = np.flatnonzero(blocks.firsts[1:] != blocks.firsts[:-1] + blocks.counts[:-1]) + 1
            rest = blocks
            for size in np.diff(np.concatenate([[0], breaks, [len(blocks)]])):
                run, rest = rest.split(int(size))
                out += self._process_run(run)
        self._ready = []
        return out

    def _process_run(self, run: EmgBlocks) -> list:
        out = []
        first_index = int(run.firsts[0])
        if self._expected_index is not None and first_index != self._expected_index:
            missing = first_index - self._expected_index
            self.gaps += 1
            if 0 < missing < self.model.window and self._last_raw is not None:
                # Hold the last sample through the gap so later samples keep their place on the grid;
                # the held samples get forces computed but are not written (no EMG message has them).
                filler = np.repeat(self._last_raw[None], missing, axis=0)
                self._unlabeled.append(missing)
                out += self._collect(self._feed(filler, np.repeat(self._fallback_imu[:, None], missing, axis=1)))
            else:
                out += self._collect(self._blender.finish())
                self._start_stream()
        imu = self.imu.for_times(run.sample_times_ns(), 1e9 / run.sample_rate, self._fallback_imu)
        self._unlabeled.append(run)
        out += self._collect(self._feed(run.samples, imu))
        self._expected_index = first_index + run.num_samples
        self._last_raw = run.samples[-1].copy()
        return out

    def _feed(self, samples: np.ndarray, imu: np.ndarray) -> list:
        x = self.model.preprocessor.process(samples.T, imu, self._state)
        return self._blender.push(x)

    def _collect(self, force_parts) -> list:
        if force_parts:
            self._forces = np.concatenate([self._forces] + [part.T for part in force_parts])
        out = []
        while self._unlabeled:
            item = self._unlabeled[0]
            needed = item if isinstance(item, int) else item.num_samples
            if self._forces.shape[0] < needed:
                break
            self._unlabeled.popleft()
            forces, self._forces = self._forces[:needed], self._forces[needed:]
            if not isinstance(item, int):
                out.append(LabeledBlocks(item, forces))
                self.blocks += len(item)
                self.samples += needed
        return out


def _emg_from_decoded(decoded, log_times) -> list:
    """decode_blocks tuples -> EmgBlocks, one per stretch of equal sample rate and channel names."""
    out = []
    start = 0
    for end in range(1, len(decoded) + 1):
        if end == len(decoded) or decoded[end][2] != decoded[start][2] or decoded[end][4] != decoded[start][4]:
            part = decoded[start:end]
            out.append(EmgBlocks(
                np.asarray(log_times[start:end], np.int64), np.asarray([d[0] for d in part], np.int64),
                np.asarray([d[1] for d in part], np.int64), np.asarray([d[3].shape[0] for d in part], np.int64),
                np.concatenate([d[3] for d in part]).astype(np.float32), part[0][2], tuple(part[0][4])))
            start = end
    return out


def _indexed_batches(files):
    """Batches from the MCAP message indexes, or None when a file has none (see mcap_index)."""
    from forceband_bags import mcap_index
    from forceband_bags.messages import decode_block_table, decode_blocks, decode_imu_samples, decode_imu_table
    from forceband_bags.typestore import EMG_TYPE

    chunk_sources = []
    for path in files:
        source = mcap_index.indexed_chunks(path, {TOPIC_EMG, TOPIC_IMU}) if path.suffix == ".mcap" else None
        if source is None:
            for opened in chunk_sources:
                opened.close()
            return None
        chunk_sources.append(source)

    def batches():
        for source in chunk_sources:
            for chunk in source:
                imu, emg = chunk.get(TOPIC_IMU), chunk.get(TOPIC_EMG)
                stamps, values = np.empty(0, np.int64), np.empty((0, 10), np.float32)
                if imu is not None and len(imu):
                    table = imu.table()
                    decoded = decode_imu_table(table) if table is not None else None
                    stamps, values = decoded if decoded is not None else decode_imu_samples(imu.messages())
                blocks = []
                if emg is not None and len(emg):
                    table = emg.table()
                    decoded = decode_block_table(table, EMG_TYPE) if table is not None else None
                    if decoded is not None:
                        block_stamps, firsts, rate, samples, names = decoded
                        blocks = [EmgBlocks(emg.log_times, block_stamps, firsts,
                                            np.full(len(firsts), samples.shape[1], np.int64),
                                            samples.reshape(-1, samples.shape[2]), rate, tuple(names))]
                    else:
                        blocks = _emg_from_decoded(decode_blocks(emg.messages(), EMG_TYPE), emg.log_times)
                yield stamps, values, blocks
    return batches()


def _rosbags_batches(in_bag: pathlib.Path):
    """Batches of READ_BATCH_MESSAGES from rosbags' own iteration (any storage rosbags reads)."""
    from rosbags.rosbag2 import Reader

    from forceband_bags.messages import decode_blocks, decode_imu_samples
    from forceband_bags.typestore import EMG_TYPE

    imu, emg, emg_times = [], [], []

    def batch():
        stamps, values = decode_imu_samples(imu)
        blocks = _emg_from_decoded(decode_blocks(emg, EMG_TYPE), emg_times) if emg else []
        for pending in (imu, emg, emg_times):
            pending.clear()
        return stamps, values, blocks

    with Reader(in_bag) as reader:
        connections = [c for c in reader.connections if c.topic in (TOPIC_EMG, TOPIC_IMU)]
        for connection, log_time, raw in reader.messages(connections=connections):
            if connection.topic == TOPIC_IMU:
                imu.append(raw)
            else:
                emg.append(raw)
                emg_times.append(log_time)
            if len(imu) + len(emg) >= READ_BATCH_MESSAGES:
                yield batch()
    yield batch()


def _batches(in_bag: pathlib.Path, info: dict, files: list):
    """(IMU stamps, IMU values, [EmgBlocks]) in log order: the MCAP index when the files have one and
    no rosbag2 compression, else rosbags."""
    from forceband_bags.dataset import is_compressed

    indexed = None if is_compressed(info) else _indexed_batches(files)
    return indexed if indexed is not None else _rosbags_batches(in_bag)


class _FileCopier(threading.Thread):
    """Copies the storage files byte for byte while the labels are computed (the copy runs in the
    kernel, so it overlaps the model on the other core)."""

    def __init__(self, pairs):
        super().__init__(daemon=True)
        self.pairs = pairs
        self.error = None

    def run(self):
        try:
            for source, target in self.pairs:
                shutil.copyfile(source, target)
        except OSError as error:
            self.error = error

    def result(self):
        self.join()
        if self.error is not None:
            raise LabelError(f"copying the input's storage files failed: {self.error}") from self.error


def _merged_metadata(original: dict, added: dict, summary_json: str) -> dict:
    """The input's metadata.yaml with what the labels writer added (topic, counts, a new file or more
    messages in the existing one) and the labels summary in custom_data: one bag to readers."""
    merged = copy.deepcopy(original)
    info = merged["rosbag2_bagfile_information"]
    info["relative_file_paths"] = list(info["relative_file_paths"]) + [
        name for name in added["relative_file_paths"] if name not in info["relative_file_paths"]]
    if "files" in info:
        for entry in added["files"]:
            same = next((f for f in info["files"] if f["path"] == entry["path"]), None)
            if same is None:
                info["files"].append(entry)
            elif entry["message_count"]:
                same.update(_spanning(same, entry), message_count=same["message_count"] + entry["message_count"])
    info["topics_with_message_count"] = list(info["topics_with_message_count"]) + added["topics_with_message_count"]
    if added["message_count"]:
        info.update(_spanning(info, added))
    info["message_count"] = info["message_count"] + added["message_count"]
    info["custom_data"] = {**(info.get("custom_data") or {}), LABEL_CUSTOM_DATA_KEY: summary_json}
    return merged


def _check_request(in_bag: pathlib.Path, out_bag: pathlib.Path):
    from forceband_bags.repair import damage_reason

    if not (in_bag / "metadata.yaml").is_file():
        reason = damage_reason(in_bag) if in_bag.is_dir() else f"{in_bag} is not a rosbag2 directory"
        raise LabelError(f"{reason or 'no metadata.yaml'}; if the recorder was killed run "
                         f"`forceband bag repair {in_bag}` first")
    if out_bag.exists():
        raise LabelError(f"{out_bag} already exists: choose a new output path (the input is never overwritten)")
    if out_bag.resolve() == in_bag.resolve():
        raise LabelError("OUT_BAG must differ from IN_BAG: the input bag is never modified")
    if not out_bag.parent.is_dir():
        raise LabelError(f"{out_bag.parent} does not exist: create it first or choose another OUT_BAG")


class _AppendedLabels:
    """The labels appended to the copy of a single indexed MCAP file (forceband_bags.mcap_append): one
    storage file that iterates in log order, original bytes kept up to its data end."""

    def __init__(self, source: pathlib.Path, staging: pathlib.Path, version: int):
        from forceband_bags.mcap_append import MessageAppender
        from forceband_bags.typestore import FINGER_FORCES_TYPE, forceband_typestore

        store = forceband_typestore()
        msgdef, _ = store.generate_msgdef(FINGER_FORCES_TYPE, ros_version=2)
        self.target = staging / source.name
        self.topic = {"topic_metadata": {
            "name": TOPIC_FINGER_FORCES_ESTIMATED, "type": FINGER_FORCES_TYPE, "serialization_format": "cdr",
            "offered_qos_profiles": [] if version >= 9 else "",
            "type_description_hash": store.hash_rihs01(FINGER_FORCES_TYPE)}}
        self._appender = MessageAppender(source, staging / f".{LABELS_FILE_STEM}.tail", TOPIC_FINGER_FORCES_ESTIMATED,
                                         FINGER_FORCES_TYPE, "ros2msg", msgdef.encode(), "cdr",
                                         {"offered_qos_profiles": "[]" if version >= 9 else ""})

    def write(self, log_times: np.ndarray, messages: np.ndarray):
        self._appender.add_messages(log_times, messages)

    def abort(self):
        self._appender.close()

    def close(self, merge) -> dict:
        """After the copy is complete: finish the file, with the merged metadata also in its "rosbag2"
        record (as rosbag2 and rosbags keep it), so the file alone still describes itself."""
        import yaml

        self._appender.flush()
        count = self._appender.count
        timing = {"starting_time": {"nanoseconds_since_epoch": self._appender.start or 0},
                  "duration": {"nanoseconds": (self._appender.end or 0) - (self._appender.start or 0)}}
        merged = merge({"relative_file_paths": [self.target.name], "message_count": count, **timing,
                        "topics_with_message_count": [{**self.topic, "message_count": count}],
                        "files": [{"path": self.target.name, **timing, "message_count": count}]})
        serialized = yaml.safe_dump(merged["rosbag2_bagfile_information"], sort_keys=False).strip()
        self._appender.finish(self.target, {"rosbag2": {"serialized_metadata": serialized}})
        return merged


class _RosbagsLabels:
    """The labels as one more storage file, through a rosbags Writer: sqlite3, split or unindexed
    MCAP bags, and bags with rosbag2 compression (the file gets the same compression)."""

    def __init__(self, staging: pathlib.Path, stem: str, info: dict):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        from forceband_bags.typestore import FINGER_FORCES_TYPE, forceband_typestore

        plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
        self.directory = staging / stem
        self._writer = Writer(self.directory, version=9 if info.get("version", 9) >= 9 else 8,
                              storage_plugin=plugins[info["storage_identifier"]])
        mode = (info.get("compression_mode") or "").lower()
        if mode in ("file", "message"):
            self._writer.set_compression(CompressionMode.FILE if mode == "file" else CompressionMode.MESSAGE,
                                         CompressionFormat.ZSTD)
        self._writer.open()
        self._connection = self._writer.add_connection(TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE,
                                                       typestore=forceband_typestore())

    def write(self, log_times: np.ndarray, messages: np.ndarray):
        for log_time, row in zip(log_times.tolist(), messages):
            self._writer.write(self._connection, log_time, row.tobytes())

    def abort(self):
        self._writer.close()

    def close(self, merge) -> dict:
        import yaml

        self._writer.close()
        info = yaml.safe_load((self.directory / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        name = info["relative_file_paths"][0]
        os.replace(self.directory / name, self.directory.parent / name)
        shutil.rmtree(self.directory)
        return merge(info)


def _labels_writer(staging: pathlib.Path, info: dict, files: list):
    """Where the labels go: appended to the copy of a single indexed MCAP file, else a new storage
    file in the input's format, version and compression, named unlike every input file."""
    from forceband_bags.dataset import is_compressed
    from forceband_bags.mcap_append import AppendError

    storage = info.get("storage_identifier")
    if storage not in ("mcap", "sqlite3"):
        raise LabelError(f"storage {storage!r} is not supported: convert the bag to mcap or sqlite3 first")
    if storage == "mcap" and not is_compressed(info) and len(files) == 1 and files[0].suffix == ".mcap":
        try:
            return _AppendedLabels(files[0], staging, info.get("version", 9))
        except AppendError:
            pass  # no summary or statistics to extend: a separate labels file instead
    taken = {p.name.split(".")[0] for p in files}
    stem = next(f"{LABELS_FILE_STEM}{suffix}" for suffix in ("", *range(1, len(files) + 2))
                if f"{LABELS_FILE_STEM}{suffix}" not in taken)
    return _RosbagsLabels(staging, stem, info)


def _spanning(first: dict, second: dict) -> dict:
    """The starting_time and duration covering both (rosbag2 metadata mappings)."""
    start = min(first["starting_time"]["nanoseconds_since_epoch"], second["starting_time"]["nanoseconds_since_epoch"])
    end = max(first["starting_time"]["nanoseconds_since_epoch"] + first["duration"]["nanoseconds"],
              second["starting_time"]["nanoseconds_since_epoch"] + second["duration"]["nanoseconds"])
    return {"starting_time": {"nanoseconds_since_epoch": start}, "duration": {"nanoseconds": end - start}}


def bag_mains(in_bag: pathlib.Path) -> float:
    """The mains the bag's session metadata states (50 or 60), 0 when it does not say."""
    from forceband_bags.dataset import custom_data, read_metadata
    from forceband_bags.session import CUSTOM_DATA_KEY

    try:
        text = custom_data(in_bag).get(CUSTOM_DATA_KEY, "")
    except (OSError, ValueError):
        return 0.0
    if not text:
        return 0.0
    stated = read_metadata(text, in_bag).get("mains_hz") or 0.0
    try:
        return float(stated) if float(stated) in (50.0, 60.0) else 0.0
    except (TypeError, ValueError):
        return 0.0


def detected_mains(in_bag: pathlib.Path, info: dict, files: list) -> float:
    """50 or 60 when that line hums in the bag's first minute of EMG (forceband_bags.mains, the dataset reader's
    rule), else 0."""
    from forceband_bags.mains import DETECT_SECONDS, detect_mains

    pieces, rate, samples = [], 0.0, 0
    batches = _batches(in_bag, info, files)
    try:
        for _, _, blocks in batches:
            for emg in blocks:
                rate = rate or emg.sample_rate
                pieces.append(emg.samples)
                samples += emg.samples.shape[0]
            if rate and samples >= DETECT_SECONDS * rate:
                break
    finally:
        batches.close()
    return detect_mains(np.concatenate(pieces), rate) if pieces else 0.0


def label_bag(in_bag, out_bag, model: ForceModel, hop: int = None, progress: bool = True,
              mains_hz: float = 0.0) -> dict:
    """Write OUT_BAG = IN_BAG + /forceband/finger_forces; returns a summary dict. mains_hz: the mains to
    notch (50 or 60); 0 = the bag's session metadata's, else the one detected in its EMG, else the checkpoint's
    notches (a calibrated checkpoint notches its user's mains, as the live node does)."""
    import yaml
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError
    from tqdm import tqdm

    in_bag, out_bag = pathlib.Path(in_bag), pathlib.Path(out_bag)
    _check_request(in_bag, out_bag)
    try:
        with Reader(in_bag) as reader:
            topics = {c.topic: c.msgcount for c in reader.connections}
    except (ReaderError, OSError, KeyError) as error:
        raise LabelError(f"cannot read {in_bag}: {error}; `forceband bag repair {in_bag}` rebuilds a damaged "
                         "bag") from error
    if TOPIC_FINGER_FORCES_ESTIMATED in topics:
        raise LabelError(f"{in_bag} already has {TOPIC_FINGER_FORCES_ESTIMATED}: it is labeled already")
    if TOPIC_EMG not in topics:
        raise LabelError(f"{in_bag} has no {TOPIC_EMG}: nothing to label (topics: {sorted(topics)})")
    if model.uses_imu and not topics.get(TOPIC_IMU):
        raise LabelError(f"{in_bag} has no {TOPIC_IMU} but the checkpoint reads the IMU: label it with a model "
                         "trained without it (model.use_imu: false)")
    original = yaml.safe_load((in_bag / "metadata.yaml").read_text())
    info = original["rosbag2_bagfile_information"]
    files = [in_bag / pathlib.PurePath(name).name for name in info["relative_file_paths"]]
    mains_hz, mains_source = float(mains_hz), "--mains"
    if not mains_hz:
        mains_hz, mains_source = bag_mains(in_bag), "session metadata"
    if not mains_hz:
        mains_hz, mains_source = detected_mains(in_bag, info, files), "detected"
    if mains_hz:
        model = copy.copy(model)
        model.preprocessor = model.preprocessor.for_mains(mains_hz)
    else:
        mains_source = "checkpoint"

    for killed in out_bag.parent.glob(f"{PARTIAL_PREFIX}{out_bag.name}{PARTIAL_SUFFIX}*"):
        shutil.rmtree(killed, ignore_errors=True)  # what a killed run of this same request left behind
    staging = pathlib.Path(tempfile.mkdtemp(prefix=f"{PARTIAL_PREFIX}{out_bag.name}{PARTIAL_SUFFIX}",
                                            dir=out_bag.parent))
    umask = os.umask(0o022)
    os.umask(umask)
    staging.chmod(0o777 & ~umask)  # mkdtemp makes it private; the finished bag gets the usual mode
    copier = _FileCopier([(path, staging / path.name) for path in files])
    try:
        copier.start()
        labeler = StreamLabeler(model, hop or int(DEFAULT_HOP_FRACTION * model.window))
        writer = _labels_writer(staging, info, files)
        try:
            with tqdm(total=topics[TOPIC_EMG], disable=not progress, desc="label", unit="block", unit_scale=True,
                      leave=False) as bar:
                for stamps, values, blocks in _batches(in_bag, info, files):
                    for emg in blocks or [None]:
                        _write(writer, labeler.add(stamps, values, emg))
                        stamps, values = stamps[:0], values[:0]
                    bar.update(sum(len(b) for b in blocks))
                _write(writer, labeler.finish())
        except BaseException:
            writer.abort()
            raise
        copier.result()
        summary = {"model_kind": model.kind, "channels": list(model.channel_names), "sample_rate_hz": model.sample_rate,
                   "mains_hz": list(model.preprocessor.filter_config.mains_hz), "mains_source": mains_source,
                   "blocks": labeler.blocks,
                   "samples": labeler.samples, "gaps": labeler.gaps,
                   "non_finite_emg_blocks": labeler.non_finite_emg_blocks,
                   "non_finite_imu_samples": labeler.non_finite_imu_samples, "source": str(in_bag),
                   "history": model.history}
        merged = writer.close(lambda added: _merged_metadata(original, added, json.dumps(summary, sort_keys=True)))
        (staging / "metadata.yaml").write_text(yaml.safe_dump(merged, sort_keys=False, default_flow_style=False))
        if out_bag.exists():
            raise LabelError(f"{out_bag} appeared while labeling: choose a new output path")
        _carry_truth(in_bag, out_bag)  # before the bag appears: a labeled bag on disk always has its truth file
        os.rename(staging, out_bag)
    except BaseException:
        copier.join()
        shutil.rmtree(staging, ignore_errors=True)  # never leave half a labeled bag behind
        raise
    return summary


def _carry_truth(in_bag: pathlib.Path, out_bag: pathlib.Path) -> None:
    """A simulated demonstration's truth file follows its bag, so `forceband retarget --force-source truth` and the
    f_t error report work on the labeled bag as on the source (a hard link where the file system allows)."""
    from forceband_bags.demos import truth_path

    source, target = truth_path(in_bag), truth_path(out_bag)
    if not source.is_file():
        return
    staged = target.with_name(f"{PARTIAL_PREFIX}{target.name}")
    staged.unlink(missing_ok=True)
    try:
        os.link(source, staged)
    except OSError:
        shutil.copy2(source, staged)
    os.replace(staged, target)


def _write(writer, labeled_parts):
    """Encode (through the one FingerForces encoder) and write, a stretch of equally long blocks at a time."""
    from forceband_bags.messages import encode_force_table

    for part in labeled_parts:
        emg = part.emg
        edges = np.concatenate([[0], np.flatnonzero(np.diff(emg.counts)) + 1, [len(emg)]])
        sample_edges = np.concatenate([[0], np.cumsum(emg.counts)])
        for start, stop in zip(edges[:-1].tolist(), edges[1:].tolist()):
            count = int(emg.counts[start])
            forces = part.forces[sample_edges[start]:sample_edges[stop]].reshape(stop - start, count, -1)
            writer.write(emg.log_times[start:stop], encode_force_table(emg.stamps[start:stop], emg.firsts[start:stop],
                                                                       forces, emg.sample_rate))
