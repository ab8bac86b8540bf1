import numpy as np
import pytest
import torch

from forceband_emg2force import checkpoint
from forceband_emg2force.data import WindowSampler, prepare
from forceband_emg2force.evaluate import evaluate
from forceband_emg2force.model import ModelConfig
from forceband_emg2force.train import TrainConfig, load_config, masked_huber, pretrain


def _fixed_batch_loss(model, recordings):
    sampler = WindowSampler(prepare(recordings, model.preprocessor), model.window, seed=99)
    x, force, valid = sampler.batch(0, 8)
    with torch.no_grad():
        return float(masked_huber(model.network(torch.from_numpy(x)), torch.from_numpy(force),
                                  torch.from_numpy(valid), 1.0))


def test_a_few_training_steps_reduce_the_loss(tiny_recordings, tiny_model_config, tmp_path):
    config = TrainConfig(steps=0, batch_size=8, threads=1, learning_rate=5e-3, warmup_steps=1)
    untrained = pretrain(tiny_recordings, tiny_model_config, config, tmp_path / "zero.pt")
    trained = pretrain(tiny_recordings, tiny_model_config, TrainConfig(steps=25, batch_size=8, threads=1,
                                                                       learning_rate=5e-3, warmup_steps=1),
                       tmp_path / "trained.pt", log_path=tmp_path / "log.csv")
    assert _fixed_batch_loss(trained, tiny_recordings) < 0.9 * _fixed_batch_loss(untrained, tiny_recordings)
    assert (tmp_path / "log.csv").read_text().startswith("step,loss_huber,learning_rate")


def test_training_is_deterministic_and_resumes_exactly(tiny_recordings, tiny_model_config, tmp_path):
    def config(steps):
        return TrainConfig(steps=steps, batch_size=4, threads=1, checkpoint_every=3, seed=7)

    straight = pretrain(tiny_recordings, tiny_model_config, config(6), tmp_path / "straight.pt")
    again = pretrain(tiny_recordings, tiny_model_config, config(6), tmp_path / "again.pt")
    pretrain(tiny_recordings, tiny_model_config, config(6), tmp_path / "resumed.pt", stop_after=3)
    _, state = checkpoint.load(tmp_path / "resumed.pt", with_training_state=True)
    assert state["step"] == 3
    resumed = pretrain(tiny_recordings, tiny_model_config, config(6), tmp_path / "resumed.pt")
    for name, tensor in straight.network.state_dict().items():
        assert torch.equal(tensor, again.network.state_dict()[name]), name
        assert torch.equal(tensor, resumed.network.state_dict()[name]), name
    _, state = checkpoint.load(tmp_path / "resumed.pt", with_training_state=True)
    assert state["step"] == 6


def test_resuming_into_a_different_model_is_refused(tiny_recordings, tiny_model_config, tmp_path):
    pretrain(tiny_recordings, tiny_model_config, TrainConfig(steps=1, batch_size=2, threads=1), tmp_path / "m.pt")
    other = ModelConfig(**{**vars(tiny_model_config), "use_imu": False})
    with pytest.raises(ValueError, match="--fresh"):
        pretrain(tiny_recordings, other, TrainConfig(steps=1, batch_size=2, threads=1), tmp_path / "m.pt")


def test_ridge_baseline_fits_and_beats_predicting_zero(tiny_recordings, tiny_model_config, tmp_path):
    model = pretrain(tiny_recordings, tiny_model_config, TrainConfig(), tmp_path / "ridge.pt", kind="ridge")
    metrics, _ = evaluate(checkpoint.load(tmp_path / "ridge.pt"), tiny_recordings)
    zero_mae = np.mean(np.concatenate([np.abs(r.force) for r in tiny_recordings], axis=1))
    assert model.kind == "ridge"
    assert metrics["mae_n"] < zero_mae


def test_default_config_file_matches_the_code_defaults():
    import pathlib

    import forceband_emg2force

    path = pathlib.Path(forceband_emg2force.__file__).parent.parent / "config" / "train_default.yaml"
    assert load_config(path) == load_config(None)


def test_unknown_config_keys_are_refused(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("model:\n  d_modle: 32\n")
    with pytest.raises(ValueError, match="d_modle"):
        load_config(path)
