"""EMG2Force on recordings it was not tuned to (issue 14): bags without IMU or with other tools' metadata,
50 Hz mains, the 125 Hz 16-channel Cyton + Daisy band, honest metrics, a calibration that chooses."""
import json
import logging
import subprocess
import sys

import numpy as np
import pytest

from forceband_bags import messages
from forceband_bags.dataset import read_session
from forceband_bags.typestore import EMG_TYPE, FINGER_FORCES_TYPE
from forceband_driver.schema import ANATOMICAL_CHANNELS, TOPIC_EMG, TOPIC_FINGERTIP_FORCE, TOPIC_IMU
from forceband_emg2force import checkpoint
from forceband_emg2force.calibrate import (HOLD_OUT_FRACTION, CalibrationConfig, calibrate, contact_folds, contacts,
                                          held_out_mae, split_hold_out)
from forceband_emg2force.checkpoint import ForceModel
from forceband_emg2force.data import DatasetError, Recording, load_recordings
from forceband_emg2force.evaluate import evaluate, force_metrics, markdown_table
from forceband_emg2force.model import ModelConfig
from forceband_emg2force.train import TrainConfig, fitting_inputs, pretrain

TINY = {"d_model": 16, "heads": 2, "feedforward": 32, "decoder_layers": 1, "dropout": 0.0}
QUICK = TrainConfig(steps=2, batch_size=4, threads=1, log_every=1)


def _write_emg_force_bag(path, signals, metadata_text=""):
    """A bag as another tool might write it (rosbags' Writer): EMG and fingertip force, no IMU, and the
    session metadata text as given ("" = none)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from forceband_bags.typestore import forceband_typestore

    rate, start = signals.sample_rate, 1_767_225_600_000_000_000
    store = forceband_typestore()
    path.parent.mkdir(parents=True, exist_ok=True)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        emg = writer.add_connection(TOPIC_EMG, EMG_TYPE, typestore=store)
        force = writer.add_connection(TOPIC_FINGERTIP_FORCE, FINGER_FORCES_TYPE, typestore=store)
        for first in range(0, len(signals), 25):
            stamp = start + int(first * 1e9 / rate)
            writer.write(emg, stamp, messages.encode_emg_block(stamp, first, signals.channel_names,
                                                               signals.emg_uv[first:first + 25], rate))
            writer.write(force, stamp, messages.encode_force_block(stamp, first, signals.force_n[first:first + 25],
                                                                   rate))
        if metadata_text:
            writer.set_custom_data("forceband.session", metadata_text)


@pytest.fixture(scope="module")
def subject_signals():
    from forceband_driver.subject import UserProfile, simulate_session

    return simulate_session(UserProfile.from_seed(4, 0), duration_s=12.0, seed=4, mains_hz=50.0)  # a clear hum


@pytest.fixture(scope="module")
def imu_less_dataset(tmp_path_factory, subject_signals):
    root = tmp_path_factory.mktemp("imu_less")
    _write_emg_force_bag(root / "alice" / "take1", subject_signals)
    return root


def test_a_bag_without_imu_is_refused_by_an_imu_model_and_trains_without_it(imu_less_dataset, tmp_path):
    recordings = load_recordings(imu_less_dataset)
    assert recordings[0].missing_topics == (TOPIC_IMU,) and recordings[0].valid.all()
    with pytest.raises(DatasetError, match=f"{TOPIC_IMU} is missing from 1 session.*take1.*use_imu: false"):
        pretrain(recordings, ModelConfig(**TINY), QUICK, tmp_path / "imu.pt")
    assert not (tmp_path / "imu.pt").exists()
    model = pretrain(recordings, ModelConfig(**TINY, use_imu=False), QUICK, tmp_path / "no_imu.pt", progress=False)
    metrics, _ = evaluate(model, recordings)
    assert np.isfinite(metrics["mae_n"]) and metrics["samples"] == recordings[0].num_samples


@pytest.mark.parametrize("text, user, kept", [
    ("", "alice", {}),                                                   # no metadata at all
    ("user_id: bob\nsession_kind: pretrain\nlab: north", "bob", {"lab": "north"}),  # YAML, a key of its own
    (json.dumps({"user": "x", "task": "pour", "session_kind": "calibration"}), "alice", {"user": "x", "task": "pour"}),
])
def test_other_tools_metadata_is_read_with_a_warning_and_its_keys_kept(tmp_path, subject_signals, caplog, text, user,
                                                                       kept):
    bag = tmp_path / "alice" / "take1"
    _write_emg_force_bag(bag, subject_signals, metadata_text=text)
    with caplog.at_level(logging.INFO, logger="forceband_bags"):
        session = read_session(bag, root=tmp_path)
    assert session.metadata["user_id"] == user
    assert {k: session.metadata[k] for k in kept} == kept
    if user == "alice":
        assert any("take1" in r.getMessage() and "alice" in r.getMessage() for r in caplog.records)
    assert read_session(bag, root=tmp_path, user_id="carol").metadata["user_id"] == (user if user == "bob" else "carol")


def test_mains_is_detected_per_session_and_notched_for_it(imu_less_dataset, tmp_path, subject_signals):
    session = read_session(imu_less_dataset / "alice" / "take1")
    assert session.mains_hz == 50.0 and session.metadata["mains_source"] == "detected"
    stated = tmp_path / "stated"
    _write_emg_force_bag(stated, subject_signals, metadata_text=json.dumps({"user_id": "u", "mains_hz": 60}))
    assert read_session(stated).mains_hz == 60.0 and read_session(stated).metadata["mains_source"] == "metadata"
    recording = load_recordings(imu_less_dataset)[0]
    model = pretrain([recording], ModelConfig(**TINY, use_imu=False), QUICK, tmp_path / "m.pt", progress=False)
    assert model.preprocessor.filter_config.mains_hz == (50.0,)
    assert model.preprocessor.for_mains(60.0).filter_config.notch_frequencies() == (60.0, 120.0)


def test_metrics_say_no_contacts_and_give_r_offline_and_causal(tiny_checkpoint, tiny_recordings):
    target = np.zeros((5, 50))
    target[0, 10:30] = 4.0
    metrics = force_metrics(target * 0.5 + 0.1, target)
    assert metrics["per_finger"]["thumb"]["r"] == pytest.approx(1.0)
    assert metrics["per_finger"]["ring"]["r"] is None and metrics["per_finger"]["ring"]["pr_auc"] is None
    assert "no contacts" in markdown_table(metrics) and "nan" not in markdown_table(metrics).lower()
    model = checkpoint.load(tiny_checkpoint)
    evaluation, _ = evaluate(model, [r for r in tiny_recordings if r.kind != "calibration"])
    assert set(evaluation["causal"]["per_finger"]) == set(evaluation["per_finger"])
    json.dumps(evaluation, allow_nan=False)


def test_causal_predictions_never_see_the_future(tiny_checkpoint, tiny_recordings):
    from forceband_emg2force.data import prepare
    from forceband_emg2force.estimator import predict_recording_causal

    model = checkpoint.load(tiny_checkpoint)
    x = prepare(tiny_recordings[:1], model.preprocessor)[0].x[:, :2000]
    changed = x.copy()
    changed[:, 1000:] = 5.0
    hop = 25
    np.testing.assert_array_equal(predict_recording_causal(model, x, hop)[:, :1000],
                                  predict_recording_causal(model, changed, hop)[:, :1000])


def test_calibration_chooses_by_held_out_error_and_warns_when_short(tmp_path, caplog):
    from forceband_bags.simulate import simulate_dataset

    root = tmp_path / "data"
    simulate_dataset(root, users=2, minutes=0.2, calibration_minutes=0.45, seed=5, progress=False)
    recordings = load_recordings(root)
    model = pretrain([r for r in recordings if r.user_id == "user00"], ModelConfig(**TINY), QUICK,
                     tmp_path / "pre.pt", progress=False)
    mine = [r for r in recordings if r.user_id == "user01" and r.kind == "calibration"]
    with caplog.at_level(logging.WARNING, logger="forceband_emg2force"):
        calibrated = calibrate(model, mine, CalibrationConfig(steps=6, evaluate_every=3, threads=1), progress=False)
    entry = calibrated.history[-1]
    errors, per_fold = entry["held_out_mae_n"], entry["held_out_mae_n_per_fold"]
    assert set(errors) == {"uncalibrated", "scale_refit", "finetune_all", "finetune_input_and_head"}
    safe = [name for name, folds in per_fold.items()
            if all(value <= plain for value, plain in zip(folds, per_fold["uncalibrated"]))]
    assert entry["chosen"] in safe and errors[entry["chosen"]] == min(errors[name] for name in safe)
    assert errors[entry["chosen"]] <= errors["uncalibrated"]
    assert "held-out" in entry["reason"] and any("recommended 15 min" in r.getMessage() for r in caplog.records)
    folds = contact_folds(mine, model.window) or [split_hold_out(mine, model.window, HOLD_OUT_FRACTION)]
    session_scale = ForceModel(model.kind, calibrated.preprocessor.with_user_emg_scale(fitting_inputs(mine)),
                               network=model.network, model_config=model.model_config)
    assert per_fold["scale_refit"] == pytest.approx([held_out_mae(session_scale, held) for _, held in folds], abs=2e-4)
    ridge = pretrain([r for r in recordings if r.user_id == "user00"], ModelConfig(**TINY), QUICK,
                     tmp_path / "ridge.pt", kind="ridge")
    assert calibrate(ridge, mine, CalibrationConfig(threads=1)).history[-1]["chosen"] in ("uncalibrated", "refit")


def test_calibration_holds_out_presses_while_fitting_grips_and_the_other_way_round():
    """Tasks are not the protocol: the held-out data is another kind of contact, found from the fingertip
    forces alone; data with one kind only falls back to holding out its end in time."""
    n = 3000
    force = np.zeros((5, n))
    force[0, 100:400] = 6.0                                   # thumb alone
    force[1, 700:1000], force[2, 700:1000] = 5.0, 0.8         # index, its neighbour dragged along
    force[0, 1300:1600], force[1, 1300:1600] = 8.0, 8.0       # two-finger pinch
    force[0, 1900:2200], force[1:, 1900:2200] = 10.0, 2.5     # five-finger grip: four fingers balance the thumb
    force[1, 2260:2300] = 1.0                                 # within the same rest gap (< 0.5 s): same contact
    force[1, 2600:2900] = 4.0                                 # index alone
    recording = Recording(emg=np.zeros((8, n)), imu=np.zeros((10, n)), force=force,
                          channel_names=tuple(ANATOMICAL_CHANNELS), kind="calibration")
    pieces = contacts(recording, rest_samples=125)
    assert [opposed for _, _, opposed in pieces] == [False, False, True, True, False]
    assert pieces[0][0] == 0 and pieces[-1][1] == n and all(a[1] == b[0] for a, b in zip(pieces, pieces[1:]))
    (grips, presses), (presses_again, grips_again) = contact_folds([recording], window=200)
    assert [p.num_samples for p in grips] == [p.num_samples for p in grips_again]
    assert [p.num_samples for p in presses] == [p.num_samples for p in presses_again]
    assert sum(p.num_samples for p in grips + presses) == n
    assert all(p.force[0].max() > 0 and p.force[1:].max() > 0 for p in grips)
    assert all(p.force[0].max() == 0 or p.force[1:].max() == 0 for p in presses)
    presses_only = recording.part(0, 1150, "")
    assert contact_folds([presses_only], window=200) == []


def test_daisy_band_trains_calibrates_evaluates_labels_and_streams(tmp_path):
    """125 Hz, 16 channels end to end; a 250 Hz model refuses the stream with the way to fix it."""
    from forceband_bags.simulate import DAISY_CHANNELS, simulate_dataset
    from forceband_emg2force.estimator import StreamingEstimator
    from forceband_emg2force.label import label_bag

    root = tmp_path / "daisy"
    simulate_dataset(root, users=2, minutes=0.2, calibration_minutes=0.2, seed=6, progress=False, band="daisy",
                     mains="50")
    recordings = load_recordings(root)
    assert {r.sample_rate for r in recordings} == {125.0} and recordings[0].channel_names == DAISY_CHANNELS
    model = pretrain([r for r in recordings if r.user_id == "user00"], ModelConfig(**TINY), QUICK,
                     tmp_path / "daisy.pt", progress=False)
    assert model.sample_rate == 125.0 and model.window == 625
    user = [r for r in recordings if r.user_id == "user01"]
    calibrated = calibrate(model, [r for r in user if r.kind == "calibration"], CalibrationConfig(steps=2, threads=1),
                           progress=False)
    checkpoint.save(tmp_path / "user01.pt", calibrated)
    metrics, _ = evaluate(checkpoint.load(tmp_path / "user01.pt"), [r for r in user if r.kind != "calibration"])
    assert metrics["sample_rate_hz"] == 125.0 and np.isfinite(metrics["causal"]["mae_n"])
    bag = sorted(p.parent for p in (root / "user01").rglob("metadata.yaml"))[-1]
    summary = label_bag(bag, tmp_path / "labeled", calibrated, progress=False)
    assert summary["samples"] == read_session(bag).num_samples and summary["sample_rate_hz"] == 125.0
    live = StreamingEstimator(calibrated)
    emg = user[-1].emg.T
    live.add_emg(0, 0, 125.0, DAISY_CHANNELS, emg[:50])
    assert live.estimate()[0].forces.shape == (50, 5)
    eight = pretrain(load_recordings(_eight_channel_dataset(tmp_path)), ModelConfig(**TINY), QUICK,
                     tmp_path / "cyton.pt", progress=False)
    with pytest.raises(checkpoint.CheckpointError, match="125 Hz but the model runs at 250 Hz.*forceband train"):
        StreamingEstimator(eight).add_emg(0, 0, 125.0, tuple(ANATOMICAL_CHANNELS), emg[:50, :8])


def _eight_channel_dataset(tmp_path):
    from forceband_bags.simulate import simulate_dataset

    root = tmp_path / "cyton"
    simulate_dataset(root, users=1, minutes=0.1, calibration_minutes=0, seed=7, progress=False)
    return root


def test_cli_quiet_stats_out_and_saved_predictions(tiny_dataset, tiny_checkpoint, tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "forceband_driver.forceband_cli", *args], capture_output=True,
                              text=True, timeout=240)

    png = tmp_path / "plots" / "stats.png"
    result = run("dataset", "stats", str(tiny_dataset), "--out", str(png), "--quiet")
    assert result.returncode == 0, result.stderr
    assert png.is_file() and not list(tiny_dataset.glob("*.png"))
    saved = tmp_path / "predictions.npz"
    result = run("evaluate", "--model", str(tiny_checkpoint), "--data", str(tiny_dataset), "--save-predictions",
                 str(saved), "--threads", "1")
    assert result.returncode == 0, result.stderr
    assert "causal MAE" in result.stdout
    arrays = np.load(saved)
    assert arrays["predicted_0"].shape == arrays["measured_0"].shape == arrays["causal_0"].shape
    result = run("calibrate", "--model", str(tiny_checkpoint), "--data", str(tiny_dataset), "--user", "user01",
                 "--out", str(tmp_path / "u.pt"), "--steps", "2", "--threads", "1", "--quiet")
    assert result.returncode == 0, result.stderr
    assert "chosen because" in result.stdout and "\r" not in result.stderr
    assert "shorter than the recommended 15 min" in result.stderr


def test_the_live_estimator_says_when_the_stream_hums_at_another_mains(subject_signals, tmp_path):
    from dataclasses import replace

    from forceband_emg2force.data import recording_from_signals
    from forceband_emg2force.estimator import StreamingEstimator

    recording = replace(recording_from_signals(subject_signals), mains_hz=60.0)  # told wrong: notches 60
    model = pretrain([recording], ModelConfig(**TINY), QUICK, tmp_path / "m.pt", progress=False)
    live = StreamingEstimator(model)
    for first in range(0, len(subject_signals), 10):
        live.add_emg(first, first * 4_000_000, 250.0, subject_signals.channel_names,
                     subject_signals.emg_uv[first:first + 10])
    assert live.detected_mains_hz == 50.0 and "set mains_hz:=50" in live.mains_mismatch
    live.model.preprocessor = live.preprocessor = model.preprocessor.for_mains(50.0)
    assert live.mains_mismatch == ""
