"""Per-user calibration (paper section 3 and appendix D: ~15 minutes with fingertip sensors).

What changes between users is where the electrodes sit over the muscles, how strongly each channel
picks them up, how much postural activity each muscle carries, and how hard that user presses for a
given activation. Calibration therefore
  1. refits the per-channel EMG scale on the user's data (channel gains; pre-training scaled every
     user's EMG by their own statistics so the model expects exactly this; IMU statistics stay), then
  2. fine-tunes, by default, every layer at a learning rate below pre-training (1e-3 vs 2e-3) for a few
     hundred steps: starting from the pre-trained weights and stopping early is itself the
     regulariser. We measured the alternative `trainable: input_and_head` (only the input stems of
     both branches, the encoders' output LayerNorms and the force head; the decoder frozen) on the
     simulated dataset (first ablation run): held-out MAE 0.381 N against 0.325 N for all layers,
     as a user's electrode shift and postural pattern change more than a channel re-mix and an
     output scale can absorb. input_and_head remains the choice for very short calibrations (a few
     minutes) where fine-tuning everything would over-fit.
The classical baseline is refitted on the user's data, which is what that method does per user.
"""
from dataclasses import dataclass

from forceband_emg2force import checkpoint as checkpoint_io
from forceband_emg2force.baseline import RidgeBaseline
from forceband_emg2force.checkpoint import ForceModel
from forceband_emg2force.data import WindowSampler, prepare
from forceband_emg2force.preprocessing import Preprocessor
from forceband_emg2force.train import Distributed, TrainConfig, configure_threads, optimise

TRAINABLE_CHOICES = ("input_and_head", "all")
CALIBRATED_PREFIXES = ("time_encoder.stem.", "time_encoder.norm.", "spectrogram_encoder.stem.",
                       "spectrogram_encoder.to_rgb.", "spectrogram_encoder.norm.", "head.")


@dataclass
class CalibrationConfig:
    steps: int = 300
    learning_rate: float = 1e-3
    trainable: str = "all"
    refit_normalisation: bool = True
    seed: int = 0
    batch_size: int = 16
    threads: int = 2

    def __post_init__(self):
        if self.trainable not in TRAINABLE_CHOICES:
            raise ValueError(f"trainable={self.trainable!r}: choose one of {TRAINABLE_CHOICES}")
        if self.steps < 0 or self.learning_rate <= 0:
            raise ValueError("calibration steps must be >= 0 and learning_rate > 0")


def select_trainable(network, trainable: str) -> list:
    """Freeze everything but the calibrated layers; returns the names left trainable."""
    names = []
    for name, parameter in network.named_parameters():
        keep = trainable == "all" or name.startswith(CALIBRATED_PREFIXES)
        if keep and name.startswith("spectrogram_encoder.backbone.") and network.config.freeze_dinov3:
            keep = False
        parameter.requires_grad_(keep)
        if keep:
            names.append(name)
    return names


def calibrate(model: ForceModel, recordings, config: CalibrationConfig = CalibrationConfig()) -> ForceModel:
    """A new ForceModel adapted to the user of `recordings` (which must carry fingertip force)."""
    with_force = [r for r in recordings if r.force is not None]
    if not with_force:
        raise ValueError("calibration needs the user's sessions with fingertip force (session_kind calibration)")
    for recording in with_force:
        model.check_channels(recording.channel_names)
    users = sorted({r.user_id for r in with_force})
    preprocessor = Preprocessor(model.channel_names, model.preprocessor.filter_config, model.preprocessor.stats)
    if config.refit_normalisation:
        preprocessor = model.preprocessor.with_user_emg_scale((r.emg, r.imu) for r in with_force)
    sampler = WindowSampler(prepare(with_force, preprocessor), model.window, config.seed)
    minutes = sum(r.num_samples for r in with_force) / preprocessor.filter_config.sample_rate / 60.0
    entry = {"stage": "calibrate", "users": users, "minutes": round(minutes, 2), "trainable": config.trainable,
             "refit_normalisation": config.refit_normalisation, "steps": config.steps}
    if model.kind == "ridge":
        ridge = RidgeBaseline(model.channel_names, model.ridge.active_channels, model.ridge.alpha)
        ridge.fit(sampler.sequential(hop=model.window // 2))
        return ForceModel("ridge", preprocessor, ridge=ridge, train_config=model.train_config,
                          history=model.history + [entry])

    import copy

    import torch

    configure_threads(config.threads)
    network = copy.deepcopy(model.network)
    entry["trainable_parameters"] = select_trainable(network, config.trainable)
    train_config = TrainConfig(seed=config.seed, steps=config.steps, batch_size=config.batch_size,
                               learning_rate=config.learning_rate, warmup_steps=20, threads=config.threads,
                               device="cpu" if next(network.parameters()).device.type == "cpu" else "cuda")
    torch.manual_seed(config.seed)
    optimise(network, sampler, train_config, config.steps, config.learning_rate, Distributed(train_config.device),
             description="calibrate")
    for parameter in network.parameters():
        parameter.requires_grad_(True)
    return ForceModel("emg2force", preprocessor, network=network, model_config=model.model_config,
                      train_config=model.train_config, history=model.history + [entry])


def calibrate_file(model_path, recordings, out_path, config: CalibrationConfig = CalibrationConfig()) -> ForceModel:
    calibrated = calibrate(checkpoint_io.load(model_path), recordings, config)
    checkpoint_io.save(out_path, calibrated)
    return calibrated
