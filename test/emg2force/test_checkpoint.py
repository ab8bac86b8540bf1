import numpy as np
import pytest

from forceband_emg2force import checkpoint
from forceband_emg2force.checkpoint import CheckpointError
from forceband_emg2force.data import prepare


def test_round_trip_keeps_weights_preprocessing_and_channels(tiny_checkpoint, tiny_recordings, tmp_path):
    model = checkpoint.load(tiny_checkpoint)
    copy_path = tmp_path / "copy.pt"
    checkpoint.save(copy_path, model)
    restored = checkpoint.load(copy_path)
    assert restored.channel_names == model.channel_names
    assert restored.preprocessor.to_dict() == model.preprocessor.to_dict()
    assert restored.train_config == model.train_config
    x_original = prepare(tiny_recordings[:1], model.preprocessor)[0].x[:, :1250]
    x_restored = prepare(tiny_recordings[:1], restored.preprocessor)[0].x[:, :1250]
    np.testing.assert_array_equal(x_original, x_restored)
    np.testing.assert_allclose(restored.predict(x_original[None]), model.predict(x_original[None]), atol=1e-6)


def test_mismatching_channels_missing_and_foreign_files_are_refused(tiny_checkpoint, tmp_path):
    model = checkpoint.load(tiny_checkpoint)
    with pytest.raises(CheckpointError, match="trained on 8 EMG channels"):
        model.check_channels(tuple(f"EVEN{i}" for i in range(1, 9)))
    with pytest.raises(CheckpointError, match="does not exist"):
        checkpoint.load(tmp_path / "absent.pt")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable"):
        checkpoint.load(garbage)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(tiny_checkpoint.read_bytes()[:2000])
    with pytest.raises(CheckpointError):
        checkpoint.load(truncated)
