"""Offline labeling of a real bag on disk (written by the dataset simulator through forceband_bags)."""
import hashlib
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader

from forceband_bags.messages import decode_block
from forceband_bags.typestore import EMG_TYPE, FINGER_FORCES_TYPE
from forceband_driver.schema import TOPIC_EMG, TOPIC_FINGER_FORCES_ESTIMATED
from forceband_emg2force import checkpoint, label
from forceband_emg2force.data import load_recordings, prepare
from forceband_emg2force.estimator import predict_recording
from forceband_emg2force.label import DEFAULT_HOP_FRACTION, LABEL_CUSTOM_DATA_KEY, LabelError, label_bag


def _digest(directory: pathlib.Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.iterdir())}


def _blocks(bag, topic, msgtype):
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [decode_block(raw, msgtype) for _, _, raw in reader.messages(connections=connections)]


def _counts(bag):
    with Reader(bag) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


@pytest.fixture(scope="module")
def session_bag(tiny_dataset):
    bags = sorted(p.parent for p in tiny_dataset.rglob("metadata.yaml"))
    return max(bags, key=lambda p: sum(f.stat().st_size for f in p.iterdir()))


def test_label_writes_a_force_for_every_emg_sample_and_leaves_the_input_alone(session_bag, tiny_checkpoint,
                                                                               tmp_path):
    model = checkpoint.load(tiny_checkpoint)
    before = _digest(session_bag)
    out = tmp_path / "labeled"
    summary = label_bag(session_bag, out, model, progress=False)
    assert _digest(session_bag) == before

    emg = _blocks(session_bag, TOPIC_EMG, EMG_TYPE)
    forces = _blocks(out, TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    assert [(f[0], f[1], f[3].shape[0]) for f in forces] == [(e[0], e[1], e[3].shape[0]) for e in emg]
    assert summary["samples"] == sum(e[3].shape[0] for e in emg)
    assert _counts(out) == {**_counts(session_bag), TOPIC_FINGER_FORCES_ESTIMATED: len(emg)}

    labeled = np.concatenate([f[3] for f in forces]).T
    recording = load_recordings(session_bag)[0]
    offline = predict_recording(model, prepare([recording], model.preprocessor)[0].x,
                                hop=int(DEFAULT_HOP_FRACTION * model.window))
    np.testing.assert_allclose(labeled, offline, atol=1e-4)


def test_label_refuses_to_overwrite_or_relabel(session_bag, tiny_checkpoint, tmp_path):
    model = checkpoint.load(tiny_checkpoint)
    existing = tmp_path / "exists"
    existing.mkdir()
    with pytest.raises(LabelError, match="already exists"):
        label_bag(session_bag, existing, model, progress=False)
    labeled = tmp_path / "labeled"
    label_bag(session_bag, labeled, model, progress=False)
    with pytest.raises(LabelError, match="labeled already"):
        label_bag(labeled, tmp_path / "twice", model, progress=False)
    assert not (tmp_path / "twice").exists()


def test_label_with_a_checkpoint_for_other_channels_leaves_no_output(tiny_dataset, tiny_recordings, tiny_model_config,
                                                                    tmp_path):
    from dataclasses import replace

    from forceband_emg2force.checkpoint import CheckpointError
    from forceband_emg2force.train import TrainConfig, pretrain

    renamed = [replace(r, channel_names=tuple(f"EVEN{i}" for i in range(1, 9))) for r in tiny_recordings]
    other = pretrain(renamed, tiny_model_config, TrainConfig(), tmp_path / "even.pt", kind="ridge")
    bag = sorted(p.parent for p in tiny_dataset.rglob("metadata.yaml"))[0]
    with pytest.raises(CheckpointError, match="trained on 8 EMG channels"):
        label_bag(bag, tmp_path / "out", other, progress=False)
    assert not (tmp_path / "out").exists()


def _rewritten(source, target, storage="mcap", drop=(), corrupt=(), compression=None):
    """A copy of a bag through rosbags (another storage or rosbag2 compression, EMG blocks dropped or
    overwritten with NaN)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat

    from forceband_bags.dataset import custom_data
    from forceband_bags.messages import encode_emg_block

    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    writer = Writer(target, version=9, storage_plugin=plugin)
    if compression is not None:
        writer.set_compression(compression, CompressionFormat.ZSTD)
    with Reader(source) as reader, writer:
        copies = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest)
                  for c in reader.connections}
        emg_seen = 0
        for connection, log_time, raw in reader.messages():
            if connection.topic == TOPIC_EMG:
                emg_seen += 1
                if emg_seen in drop:
                    continue
                if emg_seen in corrupt:
                    stamp, first, rate, samples, names = decode_block(raw, EMG_TYPE)
                    raw = encode_emg_block(stamp, first, names, np.full_like(samples, np.nan), rate)
            writer.write(copies[connection.id], log_time, raw)
        for key, value in custom_data(source).items():
            writer.set_custom_data(key, value)
    return target


@pytest.mark.parametrize("drop", [(150,), tuple(range(150, 290))], ids=["one block", "longer than a window"])
def test_dropped_emg_blocks_are_a_gap_not_a_shift(session_bag, tiny_checkpoint, tmp_path, drop):
    """A copy of the bag with EMG blocks removed (as a lossy USB link would): every remaining block
    still gets its forces, the missing ones none, and samples after the gap keep their indices (a gap
    shorter than a window is bridged, a longer one starts a fresh stream)."""
    lossy = _rewritten(session_bag, tmp_path / "lossy", drop=drop)
    summary = label_bag(lossy, tmp_path / "labeled", checkpoint.load(tiny_checkpoint), progress=False)
    emg = _blocks(lossy, TOPIC_EMG, EMG_TYPE)
    forces = _blocks(tmp_path / "labeled", TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    assert summary["gaps"] == 1
    assert [(f[0], f[1], f[3].shape[0]) for f in forces] == [(e[0], e[1], e[3].shape[0]) for e in emg]
    assert all(np.all(np.isfinite(f[3])) for f in forces)


def _messages(bag) -> dict:
    from rosbags.highlevel import AnyReader

    found = {}
    with AnyReader([pathlib.Path(bag)]) as reader:
        for connection, log_time, raw in reader.messages():
            found.setdefault(connection.topic, []).append((log_time, bytes(raw)))
    return found


def test_labeled_bag_reads_as_one_bag_with_the_original_bytes(session_bag, tiny_checkpoint, tmp_path):
    """A single indexed MCAP: its data section is kept byte for byte and the labels are appended as
    chunks of their own, so every reader sees one time-ordered bag."""
    from rosbags.highlevel import AnyReader

    from forceband_bags.dataset import custom_data, read_session

    from mcap.reader import make_reader

    from forceband_bags.mcap_append import data_end_offset

    out = tmp_path / "labeled"
    summary = label_bag(session_bag, out, checkpoint.load(tiny_checkpoint), progress=False)
    (source,) = session_bag.glob("*.mcap")
    assert sorted(p.name for p in out.iterdir()) == [source.name, "metadata.yaml"]
    with source.open("rb") as stream:
        kept = data_end_offset(stream)
    assert (out / source.name).read_bytes()[:kept] == source.read_bytes()[:kept], "the original data section changed"

    before, after = _messages(session_bag), _messages(out)
    assert {topic: after[topic] for topic in before} == before
    with AnyReader([out]) as reader:
        log_times = [t for _, t, _ in reader.messages()]
    assert log_times == sorted(log_times), "the labeled bag does not iterate in log-time order"
    with (out / source.name).open("rb") as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == len(log_times)
    labels = after[TOPIC_FINGER_FORCES_ESTIMATED]
    emg_times = [t for t, _ in before[TOPIC_EMG]]
    assert [t for t, _ in labels] == emg_times and len(labels) == summary["blocks"]

    original, labeled = read_session(session_bag), read_session(out, force_topic=TOPIC_FINGER_FORCES_ESTIMATED)
    np.testing.assert_array_equal(labeled.emg, original.emg)
    np.testing.assert_array_equal(labeled.imu, original.imu)
    assert labeled.metadata == original.metadata
    decoded = _blocks(out, TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    np.testing.assert_array_equal(labeled.force, np.concatenate([f[3] for f in decoded]).T)
    assert np.isfinite(labeled.force).all() and labeled.force.shape[1] == labeled.num_samples

    custom = custom_data(out)
    assert {k: v for k, v in custom.items() if k != LABEL_CUSTOM_DATA_KEY} == custom_data(session_bag)
    assert json.loads(custom[LABEL_CUSTOM_DATA_KEY])["samples"] == labeled.num_samples

    # The file's own copy of the metadata (rosbag2's "rosbag2" record, which tools read when there is
    # no metadata.yaml) is the labeled bag's, not the input's.
    with (out / source.name).open("rb") as stream:
        records = [m for m in make_reader(stream).iter_metadata() if m.name == "rosbag2"]
    assert len(records) == 1
    embedded = yaml.safe_load(records[0].metadata["serialized_metadata"])
    assert embedded == yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in embedded["topics_with_message_count"]}[
        TOPIC_FINGER_FORCES_ESTIMATED] == summary["blocks"]


def test_a_sqlite3_bag_read_in_small_batches_gets_the_same_labels(session_bag, tiny_checkpoint, tmp_path,
                                                                  monkeypatch):
    """The rosbags path (no MCAP index), cut into batches of 37 messages, labels exactly like the MCAP
    index path reading whole chunks: labels do not depend on how the stream is batched."""
    from forceband_bags import mcap_index

    assert mcap_index.indexed_chunks(next(session_bag.glob("*.mcap")), {TOPIC_EMG}) is not None
    model = checkpoint.load(tiny_checkpoint)
    sqlite_bag = _rewritten(session_bag, tmp_path / "sqlite", storage="sqlite3")
    label_bag(session_bag, tmp_path / "from_mcap", model, progress=False)
    monkeypatch.setattr(label, "READ_BATCH_MESSAGES", 37)
    label_bag(sqlite_bag, tmp_path / "from_sqlite", model, progress=False)
    assert sorted(p.suffix for p in (tmp_path / "from_sqlite").iterdir()) == [".db3", ".db3", ".yaml"]
    from_mcap = _blocks(tmp_path / "from_mcap", TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    from_sqlite = _blocks(tmp_path / "from_sqlite", TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    assert [(f[0], f[1]) for f in from_sqlite] == [(f[0], f[1]) for f in from_mcap]
    np.testing.assert_allclose(np.concatenate([f[3] for f in from_sqlite]),
                               np.concatenate([f[3] for f in from_mcap]), atol=1e-5)
    assert _counts(tmp_path / "from_sqlite") == {**_counts(sqlite_bag), TOPIC_FINGER_FORCES_ESTIMATED: len(from_mcap)}
    assert _messages(tmp_path / "from_sqlite")[TOPIC_EMG] == _messages(sqlite_bag)[TOPIC_EMG]


@pytest.mark.parametrize("mode", ["MESSAGE", "FILE"])
def test_a_compressed_bag_is_labeled_in_its_own_compression(session_bag, tiny_checkpoint, tmp_path, mode):
    """rosbag2 zstd compression (per message or per file) goes through rosbags; the labels file is
    compressed the same way, so the merged bag still reads as one."""
    from rosbags.rosbag2.enums import CompressionMode

    compressed = _rewritten(session_bag, tmp_path / "zstd", compression=getattr(CompressionMode, mode))
    label_bag(compressed, tmp_path / "labeled", checkpoint.load(tiny_checkpoint), progress=False)
    before, after = _messages(compressed), _messages(tmp_path / "labeled")
    assert {topic: after[topic] for topic in before} == before
    emg = _blocks(compressed, TOPIC_EMG, EMG_TYPE)
    forces = _blocks(tmp_path / "labeled", TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    assert [(f[0], f[1], f[3].shape[0]) for f in forces] == [(e[0], e[1], e[3].shape[0]) for e in emg]
    assert all(np.isfinite(f[3]).all() for f in forces)


def test_a_labeling_that_fails_leaves_nothing(session_bag, tiny_checkpoint, tmp_path):
    """The model fails (out of memory) while the input is being copied and read: no OUT_BAG, no staging
    directory, the input untouched."""
    before = _digest(session_bag)
    model = checkpoint.load(tiny_checkpoint)

    def out_of_memory(windows, *args, **kwargs):
        raise MemoryError("out of memory")

    model.predict = out_of_memory
    with pytest.raises(MemoryError):
        label_bag(session_bag, tmp_path / "out", model, progress=False)
    assert not list(tmp_path.iterdir()), "no OUT_BAG and no staging directory left"
    assert _digest(session_bag) == before


def test_a_block_with_nan_is_left_out_as_a_gap(session_bag, tiny_checkpoint, tmp_path):
    """A NaN in one EMG block must not poison the filter state for the rest of the session: the block is
    counted and labeled exactly as if it had been lost in transit."""
    model = checkpoint.load(tiny_checkpoint)
    broken = _rewritten(session_bag, tmp_path / "broken", corrupt=(150,))
    summary = label_bag(broken, tmp_path / "broken_labeled", model, progress=False)
    lossy = _rewritten(session_bag, tmp_path / "lossy", drop=(150,))
    label_bag(lossy, tmp_path / "lossy_labeled", model, progress=False)
    assert summary["non_finite_emg_blocks"] == 1 and summary["gaps"] == 1
    forces = _blocks(tmp_path / "broken_labeled", TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    expected = _blocks(tmp_path / "lossy_labeled", TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    assert [f[:2] for f in forces] == [e[:2] for e in expected]
    np.testing.assert_allclose(np.concatenate([f[3] for f in forces]), np.concatenate([e[3] for e in expected]),
                               atol=1e-6)


KILLED_MIDWAY = """
import os, signal, sys
from forceband_emg2force import checkpoint, label
model = checkpoint.load(sys.argv[1])
model.predict = lambda windows, *args, **kwargs: os.kill(os.getpid(), signal.SIGKILL)
label.label_bag(sys.argv[2], sys.argv[3], model, progress=False)
"""


def test_a_killed_labeling_leaves_no_output_bag(session_bag, tiny_checkpoint, tmp_path):
    """SIGKILL while the model runs (copy and labels half done): OUT_BAG never appears, the input is
    untouched; only a hidden .<name>.labeling-* directory is left, and the next run of the same
    request clears it away and finishes."""
    before = _digest(session_bag)
    out = tmp_path / "labeled"
    result = subprocess.run([sys.executable, "-c", KILLED_MIDWAY, str(tiny_checkpoint), str(session_bag), str(out)],
                            capture_output=True, timeout=120)
    assert result.returncode == -9, result.stderr.decode()[-2000:]
    assert not out.exists()
    left = list(tmp_path.iterdir())
    assert left and all(p.name.startswith(".labeled.labeling-") for p in left)
    assert _digest(session_bag) == before

    label_bag(session_bag, out, checkpoint.load(tiny_checkpoint), progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["labeled"]
