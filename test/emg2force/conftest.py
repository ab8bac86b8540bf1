"""Shared fixtures of the EMG2Force tests: a tiny simulated dataset on disk (real bags through the
dataset writer/reader) and a tiny model trained on it, built once per test session."""
import pytest

TINY_MODEL = {"d_model": 16, "heads": 2, "feedforward": 32, "decoder_layers": 1, "dropout": 0.0}


@pytest.fixture(scope="session", autouse=True)
def _few_threads():
    import torch

    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    from forceband_bags.simulate import simulate_dataset

    root = tmp_path_factory.mktemp("emg2force") / "dataset"
    simulate_dataset(root, users=2, minutes=0.25, calibration_minutes=0.15, seed=3, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_recordings(tiny_dataset):
    from forceband_emg2force.data import load_recordings

    return load_recordings(tiny_dataset)


@pytest.fixture(scope="session")
def tiny_model_kwargs():
    return dict(TINY_MODEL)


@pytest.fixture(scope="session")
def tiny_model_config():
    from forceband_emg2force.model import ModelConfig

    return ModelConfig(**TINY_MODEL)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory, tiny_recordings, tiny_model_config):
    """A few training steps: enough to be a real checkpoint, not to be a good model."""
    from forceband_emg2force.train import TrainConfig, pretrain

    path = tmp_path_factory.mktemp("emg2force_ckpt") / "tiny.pt"
    pretrain(tiny_recordings, tiny_model_config, TrainConfig(steps=4, batch_size=4, threads=1, log_every=2),
             path)
    return path
