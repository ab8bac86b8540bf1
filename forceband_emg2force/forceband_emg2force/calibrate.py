"""Per-user calibration that cannot make the model worse than not calibrating.

What changes between users is where the electrodes sit over the muscles, how strongly each channel
picks them up, how much postural activity each muscle carries, and how hard that user presses for a
given activation. Fine-tuning on a few minutes can fit that session instead of that person (measured
on recordings from another simulator and on real Myo + grip-force data, issue 14: calibrated MAE above
the uncalibrated model's), so calibration is a choice made on data it did not train on:

- the choice is made by cross-validation across contact types: a guided session's contacts are split into
  isolated presses and thumb-opposed pinches and grips (from the fingertip forces themselves, so any
  protocol works), and every candidate is fitted on one kind and scored on the other, both ways. Tasks
  are not the protocol; a candidate that only fits the protocol's own patterns fails this shift too. The
  last HOLD_OUT_FRACTION in time, the split used before, ranked the candidates the wrong way round: on the
  reduced Table-2 run's demonstrator (`out/table2_r10`) it preferred fine-tuning all layers (0.444 N
  there, against 0.609 N for the scale refit), which on that user's task sessions gave 0.971 N against
  0.733 N for the scale refit and 0.752 N uncalibrated. Without both kinds of contact the end in time
  is held out instead;
- candidates, each fitted on the fold's fitting part (its fingertip forces; every fold is normalised with
  the whole session's EMG scale, see scale refit):
    uncalibrated        the pre-trained model as it is;
    scale refit         the per-channel EMG scale refitted on the user's data (channel gains), weights as
                        they are. The scale needs no force and the calibrated model runs with the whole
                        session's, so every fold is scored with that one: refitted on a fold's part alone it
                        came out 20-40 % off per channel (a channel's RMS depends on the mix of contacts it
                        is taken over), which on out/table2_r10's demonstrator scored the scale refit 0.449 /
                        0.910 N against 0.681 / 0.666 N uncalibrated, where the session's scale scores 0.484
                        / 0.621 N;
    fine-tune all       every layer, from the scale refit, with an L2 pull toward the pre-trained weights
                        (L2-SP: the pre-trained solution is the prior) and early stopping on the held-out
                        error;
    fine-tune input+head  only the input stems, encoder norms and force head (fewer trainable layers,
                        the other way to regularise), also early-stopped;
- of the candidates no worse than the uncalibrated model on any fold (a calibration may not hurt on either
  shift), the one with the lowest mean held-out MAE over the folds is refitted on all the calibration data
  (a fine-tuning for the mean of its folds' early-stopping steps) and is the calibrated model; its name,
  every candidate's held-out error, the split and the reason go into the checkpoint history and the
  command's output.
The classical baseline chooses between itself and a refit on the user's data the same way.
"""
import copy
import logging
from dataclasses import dataclass

import numpy as np

from forceband_emg2force import checkpoint as checkpoint_io
from forceband_emg2force.baseline import RidgeBaseline
from forceband_emg2force.checkpoint import ForceModel
from forceband_emg2force.data import WindowSampler, prepare, usable
from forceband_emg2force.preprocessing import Preprocessor
from forceband_emg2force.train import (DEFAULT_THREADS, Distributed, TrainConfig, configure_threads, fitting_inputs,
                                       optimise)

LOG = logging.getLogger("forceband_emg2force.calibrate")
TRAINABLE_CHOICES = ("input_and_head", "all")
CALIBRATED_PREFIXES = ("time_encoder.stem.", "time_encoder.norm.", "spectrogram_encoder.stem.",
                       "spectrogram_encoder.to_rgb.", "spectrogram_encoder.norm.", "head.")
HOLD_OUT_FRACTION = 0.2
"""The time split's held-out end, for calibration data without both presses and grips."""
REST_FORCE_N = 0.3
REST_SECONDS = 0.5
"""Every finger below REST_FORCE_N for REST_SECONDS: the hand rests between two prompted contacts."""
OPPOSED_SHARE = 0.3
"""A contact is a pinch or grip when the thumb and the fingers it balances each reach this share of the larger."""
RECOMMENDED_MINUTES = 15.0
"""The calibration length the paper assumes (appendix D: about 15 minutes with fingertip sensors)."""


@dataclass
class CalibrationConfig:
    steps: int = 300
    """The most fine-tuning steps per candidate; early stopping usually ends sooner."""
    learning_rate: float = 1e-3
    trainable: str = "auto"
    """auto: choose among all four candidates (module docstring) by held-out error; all or input_and_head:
    only that fine-tuning (still against the uncalibrated and scale-refit models)."""
    refit_normalisation: bool = True
    seed: int = 0
    batch_size: int = 16
    threads: int = DEFAULT_THREADS
    anchor: float = 1e-2
    """L2-SP strength: anchor x sum of squared differences from the pre-trained weights, in the loss's
    units (N). Fixed, not tuned per user: the held-out choice is what guards against a wrong value."""
    evaluate_every: int = 25
    patience: int = 3
    """Stop a fine-tuning after this many held-out checks without improvement."""
    hold_out_fraction: float = HOLD_OUT_FRACTION

    def __post_init__(self):
        if self.trainable not in TRAINABLE_CHOICES + ("auto",):
            raise ValueError(f"trainable={self.trainable!r}: choose auto or one of {TRAINABLE_CHOICES}")
        if self.steps < 0 or self.learning_rate <= 0:
            raise ValueError("calibration steps must be >= 0 and learning_rate > 0")
        if not 0 < self.hold_out_fraction < 0.5:
            raise ValueError(f"hold_out_fraction={self.hold_out_fraction} must lie in (0, 0.5)")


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


def split_hold_out(recordings, window: int, fraction: float):
    """(fit part, held-out part): the last `fraction` of each recording long enough to give both parts
    at least one window; shorter recordings go to the fit part whole."""
    fit, held_out = [], []
    for recording in recordings:
        cut = int(round(recording.num_samples * (1.0 - fraction)))
        if cut >= window and recording.num_samples - cut >= window:
            fit.append(recording.part(0, cut, ""))
            held_out.append(recording.part(cut, recording.num_samples, " (held out)"))
        else:
            fit.append(recording)
    return fit, held_out


def contacts(recording, rest_samples: int):
    """(start, stop, opposed) pieces that tile the recording, one per contact: cut in the middle of every rest
    (all fingers below REST_FORCE_N for rest_samples or longer); opposed (a pinch or grip: the thumb balances
    the fingers) when the thumb's peak and the fingers' summed peak each reach OPPOSED_SHARE of the larger,
    else an isolated press (a finger's neighbours dragged along stay below it)."""
    active = np.flatnonzero((recording.force > REST_FORCE_N).any(axis=0) & recording.valid)
    if not active.size:
        return []
    gaps = np.flatnonzero(np.diff(active) > rest_samples)
    starts, stops = np.r_[active[0], active[gaps + 1]], np.r_[active[gaps] + 1, active[-1] + 1]
    cuts = np.r_[0, (stops[:-1] + starts[1:]) // 2, recording.num_samples]
    pieces = []
    for i, (start, stop) in enumerate(zip(starts, stops)):
        thumb = recording.force[0, start:stop].max()
        fingers = recording.force[1:, start:stop].sum(axis=0).max()
        opposed = bool(min(thumb, fingers) >= OPPOSED_SHARE * max(thumb, fingers))
        pieces.append((int(cuts[i]), int(cuts[i + 1]), opposed))
    return pieces


def contact_folds(recordings, window: int):
    """[(fit, held out)] x 2: presses held out while fitting on grips, and grips held out while fitting on
    presses; [] when the data does not have both kinds (pieces shorter than a window are left out)."""
    kinds = {False: [], True: []}
    for recording in recordings:
        rest = int(round(REST_SECONDS * recording.sample_rate))
        for start, stop, opposed in contacts(recording, rest):
            if stop - start >= window:
                kinds[opposed].append(recording.part(start, stop, f" ({'grip' if opposed else 'press'} {start})"))
    if not kinds[False] or not kinds[True]:
        return []
    return [(kinds[True], kinds[False]), (kinds[False], kinds[True])]


def held_out_mae(model: ForceModel, held_out) -> float:
    from forceband_emg2force.evaluate import predict_recordings

    pairs = predict_recordings(model, held_out)
    errors = np.concatenate([np.abs(p[:, r.valid] - r.force[:, r.valid]).ravel() for r, p in pairs])
    return float(errors.mean()) if errors.size else float("nan")


def length_warnings(minutes: float) -> list:
    if minutes >= RECOMMENDED_MINUTES:
        return []
    return [f"the calibration data is {minutes:.1f} min, shorter than the recommended {RECOMMENDED_MINUTES:g} min "
            f"(record with the fingertip sensors on for longer): with more data the held-out check that picks "
            f"the calibration is more reliable and fine-tuning can adapt the model without fitting one session"]


def _fine_tune(model, preprocessor, fit, held_out, config, trainable, progress, steps=None, start_mae=None):
    """Fine-tune from `model`'s weights with preprocessing `preprocessor`; -> (model at the best held-out
    step, best MAE, best step, trainable names). Step 0 (no fine-tuning) is a check like any other: its
    held-out MAE is start_mae, which the caller has measured already (the weights as they are with this
    preprocessing, shared by every fine-tuning of a fold). held_out None: `steps` steps without checks, the
    last weights kept (the refit on all the data)."""
    import torch

    network = copy.deepcopy(model.network)
    names = select_trainable(network, trainable)
    anchors = {name: p.detach().clone() for name, p in network.named_parameters() if p.requires_grad}
    parameters = dict(network.named_parameters())
    candidate = ForceModel("emg2force", preprocessor, network=network, model_config=model.model_config,
                           train_config=model.train_config, history=model.history)
    steps = config.steps if steps is None else steps
    best = {"mae": float("nan"), "step": steps, "state": None, "stale": 0}
    if held_out is not None:
        best.update(mae=start_mae, step=0, state=copy.deepcopy(network.state_dict()))

    def regulariser():
        return config.anchor * sum(((parameters[n] - a) ** 2).sum() for n, a in anchors.items())

    def on_evaluate(step):
        mae = held_out_mae(candidate, held_out)
        if mae < best["mae"]:
            best.update(mae=mae, step=step, state=copy.deepcopy(network.state_dict()), stale=0)
        else:
            best["stale"] += 1
        return best["stale"] >= config.patience

    device = "cpu" if next(network.parameters()).device.type == "cpu" else "cuda"
    train_config = TrainConfig(seed=config.seed, steps=steps, batch_size=config.batch_size,
                               learning_rate=config.learning_rate, warmup_steps=20, threads=config.threads,
                               weight_decay=0.0, device=device)
    torch.manual_seed(config.seed)
    sampler = WindowSampler(prepare(fit, preprocessor), model.window, config.seed)
    if steps:
        optimise(network, sampler, train_config, steps, config.learning_rate, Distributed(device),
                 description=f"calibrate ({trainable})", progress=progress,
                 on_evaluate=on_evaluate if held_out is not None else None,
                 evaluate_every=config.evaluate_every, regulariser=regulariser)
    if best["state"] is not None:
        network.load_state_dict(best["state"])
    for parameter in network.parameters():
        parameter.requires_grad_(True)
    network.eval()
    return candidate, best["mae"], best["step"], names


def _user_scale(base: Preprocessor, recordings, config) -> Preprocessor:
    return base.with_user_emg_scale(fitting_inputs(recordings)) if config.refit_normalisation else base


def _ridge_refit(model, preprocessor, recordings, config) -> ForceModel:
    ridge = RidgeBaseline(model.channel_names, model.ridge.active_channels, model.ridge.alpha,
                          sample_rate=model.sample_rate)
    ridge.fit(WindowSampler(prepare(recordings, preprocessor), model.window, config.seed).sequential(
        hop=model.window // 2))
    return ForceModel("ridge", preprocessor, ridge=ridge, train_config=model.train_config, history=model.history)


def _refit_fine_tuning(model, preprocessor, recordings, config, trainable, progress, steps):
    tuned, _, _, names = _fine_tune(model, preprocessor, recordings, None, config, trainable, progress, steps)
    return tuned, {"best_step": steps, "trainable_tensors": len(names)}


def _as_model(model: ForceModel, preprocessor: Preprocessor) -> ForceModel:
    return ForceModel(model.kind, preprocessor, network=model.network, ridge=model.ridge,
                      model_config=model.model_config, train_config=model.train_config, history=model.history)


def calibrate(model: ForceModel, recordings, config: CalibrationConfig = CalibrationConfig(),
              progress: bool = True) -> ForceModel:
    """A new ForceModel for the user of `recordings` (which must carry fingertip force): of the candidates no
    worse than the uncalibrated model on any fold, the one with the lowest mean held-out error (module
    docstring), refitted on all of them. Its history entry says what was chosen and why."""
    with_force = usable(recordings, needs_imu=model.uses_imu, purpose="calibration")
    for recording in with_force:
        model.check_channels(recording.channel_names)
        model.check_rate(recording.sample_rate, f"calibration session {recording.label}")
    users = sorted({r.user_id for r in with_force})
    minutes = sum(r.num_samples for r in with_force) / model.sample_rate / 60.0
    warnings = length_warnings(minutes)
    folds = contact_folds(with_force, model.window)
    split = "contact type: isolated presses and thumb-opposed grips, each held out while fitting on the other"
    if not folds:
        fit, held_out = split_hold_out(with_force, model.window, config.hold_out_fraction)
        folds = [(fit, held_out)] if held_out else []
        split = f"the last {config.hold_out_fraction:.0%} in time (the data does not have both presses and grips)"
    known_mains = tuple(sorted({r.mains_hz for r in with_force if r.mains_hz}))
    filters = model.preprocessor.filter_config
    if known_mains:
        from dataclasses import replace

        filters = replace(filters, mains_hz=known_mains)
    base = Preprocessor(model.channel_names, filters, model.preprocessor.stats)
    refit = _user_scale(base, with_force, config)
    entry = {"stage": "calibrate", "users": users, "minutes": round(minutes, 2), "mains_hz": list(filters.mains_hz),
             "hold_out": split if folds else None,
             "held_out_minutes": [round(sum(r.num_samples for r in held) / model.sample_rate / 60.0, 2)
                                  for _, held in folds],
             "refit_normalisation": config.refit_normalisation, "max_steps": config.steps}
    uncalibrated = _as_model(model, base)
    errors = {"uncalibrated": [held_out_mae(uncalibrated, held) for _, held in folds]}
    final = {"uncalibrated": lambda: (uncalibrated, {})}  # each candidate refitted on all the data, when chosen
    if model.kind == "ridge":
        errors["refit"] = [held_out_mae(_ridge_refit(model, refit, fit, config), held) for fit, held in folds]
        final["refit"] = lambda: (_ridge_refit(model, refit, with_force, config), {})
    else:
        configure_threads(config.threads)
        scaled = _as_model(model, refit)
        as_they_are = ([held_out_mae(scaled, held) for _, held in folds] if config.refit_normalisation
                       else errors["uncalibrated"])
        if config.refit_normalisation:
            errors["scale_refit"] = as_they_are
            final["scale_refit"] = lambda: (scaled, {})
        for trainable in (TRAINABLE_CHOICES if config.trainable == "auto" else (config.trainable,)) if folds else ():
            tuned = [_fine_tune(model, refit, fit, held, config, trainable, progress, start_mae=start)
                     for (fit, held), start in zip(folds, as_they_are)]
            name = f"finetune_{trainable}"
            errors[name] = [mae for _, mae, _, _ in tuned]
            steps = int(round(np.mean([step for _, _, step, _ in tuned])))
            final[name] = lambda trainable=trainable, steps=steps: _refit_fine_tuning(
                model, refit, with_force, config, trainable, progress, steps)
    if folds:
        means = {name: float(np.mean(values)) for name, values in errors.items()}
        safe = [name for name, values in errors.items()
                if all(value <= plain for value, plain in zip(values, errors["uncalibrated"]))]
        chosen = min(safe, key=means.get)
        reason = (f"lowest mean held-out MAE over {len(folds)} fold(s) ({split}) among the candidates no worse "
                  f"than the uncalibrated model on any fold ({', '.join(safe)}): "
                  + ", ".join(f"{name} {value:.3f} N" for name, value in means.items()))
        entry["held_out_mae_n"] = {name: round(value, 4) for name, value in means.items()}
        entry["held_out_mae_n_per_fold"] = {name: [round(v, 4) for v in values] for name, values in errors.items()}
    else:
        chosen = "refit" if model.kind == "ridge" else ("scale_refit" if config.refit_normalisation else "uncalibrated")
        reason = (f"no calibration recording is long enough to hold out {config.hold_out_fraction:.0%} and still "
                  f"train on a window ({model.window / model.sample_rate:g} s) each: the scale refit, which "
                  "cannot over-fit a session, without fine-tuning")
        warnings.append(reason)
    calibrated, info = final[chosen]()
    entry.update({"chosen": chosen, "reason": reason, "warnings": warnings, **info})
    for warning in warnings:
        LOG.warning("%s", warning)
    return ForceModel(model.kind, calibrated.preprocessor, network=calibrated.network, ridge=calibrated.ridge,
                      model_config=model.model_config, train_config=model.train_config,
                      history=model.history + [entry])


def calibrate_file(model_path, recordings, out_path, config: CalibrationConfig = CalibrationConfig()) -> ForceModel:
    calibrated = calibrate(checkpoint_io.load(model_path), recordings, config)
    checkpoint_io.save(out_path, calibrated)
    return calibrated
