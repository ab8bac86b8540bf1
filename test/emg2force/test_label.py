"""Offline labeling of a real bag on disk (written by the dataset simulator through forceband_bags)."""
import hashlib
import pathlib

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from forceband_bags.messages import decode_block
from forceband_bags.typestore import EMG_TYPE, FINGER_FORCES_TYPE
from forceband_driver.schema import TOPIC_EMG, TOPIC_FINGER_FORCES_ESTIMATED
from forceband_emg2force import checkpoint
from forceband_emg2force.data import load_recordings, prepare
from forceband_emg2force.estimator import predict_recording
from forceband_emg2force.label import LabelError, label_bag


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
    offline = predict_recording(model, prepare([recording], model.preprocessor)[0].x)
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


def test_a_dropped_emg_block_is_a_gap_not_a_shift(session_bag, tiny_checkpoint, tmp_path):
    """A copy of the bag with one EMG block removed (as a lossy USB link would): every remaining block
    still gets its forces, the missing one none, and samples after the gap keep their indices."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    lossy = tmp_path / "lossy"
    with Reader(session_bag) as reader, Writer(lossy, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        copies = {c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest)
                  for c in reader.connections}
        emg_seen = 0
        for connection, log_time, raw in reader.messages():
            if connection.topic == TOPIC_EMG:
                emg_seen += 1
                if emg_seen == 150:
                    continue
            writer.write(copies[connection.id], log_time, raw)
    summary = label_bag(lossy, tmp_path / "labeled", checkpoint.load(tiny_checkpoint), progress=False)
    emg = _blocks(lossy, TOPIC_EMG, EMG_TYPE)
    forces = _blocks(tmp_path / "labeled", TOPIC_FINGER_FORCES_ESTIMATED, FINGER_FORCES_TYPE)
    assert summary["gaps"] == 1
    assert [(f[0], f[1], f[3].shape[0]) for f in forces] == [(e[0], e[1], e[3].shape[0]) for e in emg]
    assert all(np.all(np.isfinite(f[3])) for f in forces)
