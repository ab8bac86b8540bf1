import json

import pytest
import torch

from forceband_driver.schema import ANATOMICAL_CHANNELS, FINGERS, IMU_CHANNELS, WINDOW_SAMPLES
from forceband_emg2force.model import EMG2Force, ModelConfig

DAISY_CHANNELS = tuple(f"CH{i}" for i in range(1, 17))


def _input(batch, channels, seed=0):
    return torch.randn(batch, channels + len(IMU_CHANNELS), WINDOW_SAMPLES, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("channel_names", [ANATOMICAL_CHANNELS, DAISY_CHANNELS], ids=["C8", "C16"])
@pytest.mark.parametrize("switches", [{}, {"use_spectrogram": False}, {"use_imu": False}],
                         ids=["full", "no_spectrogram", "no_imu"])
def test_output_is_five_non_negative_forces_per_sample(channel_names, switches, tiny_model_kwargs):
    model = EMG2Force(ModelConfig(**tiny_model_kwargs, **switches), channel_names).eval()
    with torch.no_grad():
        forces = model(_input(2, len(channel_names)))
    assert forces.shape == (2, len(FINGERS), WINDOW_SAMPLES)
    assert torch.all(forces >= 0)


def test_masked_channels_do_not_influence_the_output(tiny_model_kwargs):
    model = EMG2Force(ModelConfig(**tiny_model_kwargs, active_channels=["ED", "FDS"]), ANATOMICAL_CHANNELS).eval()
    x = _input(1, 8)
    changed = x.clone()
    masked = [i for i, name in enumerate(ANATOMICAL_CHANNELS) if name not in ("ED", "FDS")]
    changed[:, masked] = torch.randn(1, len(masked), WINDOW_SAMPLES) * 5
    kept = x.clone()
    kept[:, ANATOMICAL_CHANNELS.index("ED")] += 3.0
    with torch.no_grad():
        assert torch.allclose(model(x), model(changed))
        assert not torch.allclose(model(x), model(kept))


def test_no_imu_model_ignores_the_imu_rows(tiny_model_kwargs):
    model = EMG2Force(ModelConfig(**tiny_model_kwargs, use_imu=False), ANATOMICAL_CHANNELS).eval()
    x = _input(1, 8)
    changed = x.clone()
    changed[:, 8:] += 2.0
    with torch.no_grad():
        assert torch.allclose(model(x), model(changed))


def test_wrong_input_shape_and_unknown_channels_are_refused(tiny_model_kwargs):
    model = EMG2Force(ModelConfig(**tiny_model_kwargs), ANATOMICAL_CHANNELS)
    with pytest.raises(ValueError, match="expects"):
        model(_input(1, 16))
    with pytest.raises(ValueError, match="not among"):
        EMG2Force(ModelConfig(**tiny_model_kwargs, active_channels=["XYZ"]), ANATOMICAL_CHANNELS)


def test_dinov3_option_reports_a_missing_weights_directory(tmp_path, tiny_model_kwargs):
    config = ModelConfig(**tiny_model_kwargs, spectrogram_encoder="dinov3", dinov3_dir=str(tmp_path / "absent"))
    with pytest.raises(FileNotFoundError, match="never downloads"):
        EMG2Force(config, ANATOMICAL_CHANNELS)
    with pytest.raises(ValueError, match="dinov3_dir"):
        ModelConfig(spectrogram_encoder="dinov3")


def test_dinov3_encoder_loads_a_local_checkpoint_and_round_trips(tmp_path, tiny_model_kwargs):
    """A small DINOv3 ViT saved with transformers' own save_pretrained stands in for the real weights."""
    from transformers import DINOv3ViTConfig, DINOv3ViTModel

    from forceband_emg2force import checkpoint
    from forceband_emg2force.checkpoint import ForceModel
    from forceband_emg2force.preprocessing import NormalisationStats, Preprocessor

    weights = tmp_path / "dinov3-tiny"
    DINOv3ViTModel(DINOv3ViTConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                                   num_attention_heads=2, patch_size=8, num_register_tokens=2)).save_pretrained(weights)
    assert json.loads((weights / "config.json").read_text())["model_type"] == "dinov3_vit"
    network = EMG2Force(ModelConfig(**tiny_model_kwargs, spectrogram_encoder="dinov3", dinov3_dir=str(weights)),
                        ANATOMICAL_CHANNELS).eval()
    backbone = network.spectrogram_encoder.backbone
    assert not any(p.requires_grad for p in backbone.parameters())
    x = _input(1, 8)
    with torch.no_grad():
        forces = network(x)
    assert forces.shape == (1, 5, WINDOW_SAMPLES)
    stats = NormalisationStats([1.0] * 8, [0.0] * 10, [1.0] * 10)
    path = tmp_path / "dino.pt"
    checkpoint.save(path, ForceModel("emg2force", Preprocessor(ANATOMICAL_CHANNELS, stats=stats), network=network,
                                     model_config=network.config))
    (weights / "config.json").unlink()  # the checkpoint must not need the weights directory any more
    restored = checkpoint.load(path)
    assert torch.allclose(torch.from_numpy(restored.predict(x.numpy())), forces, atol=1e-5)
