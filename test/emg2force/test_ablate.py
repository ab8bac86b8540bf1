"""`forceband ablate` end to end on the tiny dataset (real bags), and its quality checks on known rows."""
import json
from dataclasses import replace

import pytest

from forceband_emg2force import checkpoint
from forceband_emg2force.ablate import AblationConfig, quality_checks, run_ablation
from forceband_emg2force.data import DatasetError
from forceband_emg2force.train import TrainConfig
from forceband_emg2force.variants import CHANNEL_SUBSETS


def test_ablation_runs_the_chosen_rows_writes_its_report_and_resumes(tiny_recordings, tiny_model_config, tmp_path):
    config = AblationConfig(steps=2, calibration_steps=1, held_out_users=1, threads=1,
                            variants=("full", "4ch", "ridge"))
    train = TrainConfig(batch_size=2, checkpoint_every=1)
    result = run_ablation(tiny_recordings, tmp_path, config, tiny_model_config, train, log=lambda _: None)

    assert [row["variant"] for row in result["rows"]] == ["full (8 ch anatomical)", "4 ch (mask)",
                                                          "classical RMS + ridge"]
    assert len(result["test_users"]) == 1 and result["test_users"][0] not in result["train_users"]
    for name in ("ablation.json", "ablation.md", "ablation.png", "full_model_report/report.json"):
        assert (tmp_path / name).is_file(), name
    assert json.loads((tmp_path / "ablation.json").read_text())["rows"] == result["rows"]
    full = result["rows"][0]
    assert full["mae_n"] >= 0 and full["cold_mae_n"] >= 0 and full["user_only_mae_n"] >= 0
    assert set(result["checks"]) >= {"full_vs_baseline_mae_reduction", "calibration_gap_closed"}

    masked = checkpoint.load(tmp_path / "models" / "4_ch__mask.pt")
    assert masked.model_config.active_channels == list(CHANNEL_SUBSETS[4])

    # Trained networks are kept: a rerun of an ablation interrupted before its table was written does not
    # train them again, and calibration and evaluation are deterministic, so it reports the same table.
    def network_stamps():
        return {p.name: p.stat().st_mtime_ns for p in (tmp_path / "models").iterdir() if "ridge" not in p.name}

    stamps = network_stamps()
    assert len(stamps) == 3  # full, 4 ch and the held-out user's user-only model
    (tmp_path / "ablation.json").unlink()
    log = []
    again = run_ablation(tiny_recordings, tmp_path, config, tiny_model_config, train, log=log.append)
    assert network_stamps() == stamps
    assert again["rows"] == result["rows"]
    assert not any("reusing" in line for line in log)


@pytest.fixture(scope="module")
def three_user_recordings(tmp_path_factory):
    from forceband_bags.simulate import simulate_dataset
    from forceband_emg2force.data import load_recordings

    root = tmp_path_factory.mktemp("ablate") / "dataset"
    simulate_dataset(root, users=3, minutes=0.2, calibration_minutes=0.1, seed=5, progress=False)
    return load_recordings(root)


def test_splits_hold_out_disjoint_users_run_separately_and_average(three_user_recordings, tiny_model_config,
                                                                   tmp_path):
    train = TrainConfig(steps=2, batch_size=2, checkpoint_every=1)   # no ablation steps: the training config's
    config = AblationConfig(calibration_steps=1, held_out_users=1, threads=1, variants=("full", "ridge"), splits=2)
    quiet = dict(model_config=tiny_model_config, train_config=train, log=lambda _: None)

    # One split in its own process first (as on a cluster): only its folder is written.
    second = run_ablation(three_user_recordings, tmp_path, replace(config, only_split=1), **quiet)
    assert (tmp_path / "split-1" / "ablation.json").is_file()
    assert not (tmp_path / "split-0").exists() and not (tmp_path / "ablation.json").exists()
    stamp = (tmp_path / "split-1" / "ablation.json").stat().st_mtime_ns

    # The aggregating run reuses the finished split and runs the other one.
    log = []
    result = run_ablation(three_user_recordings, tmp_path, config, **{**quiet, "log": log.append})
    assert (tmp_path / "split-1" / "ablation.json").stat().st_mtime_ns == stamp
    assert any("split 1: reusing" in line for line in log)
    first_users, second_users = (split["test_users"] for split in result["splits"])
    assert second_users == second["test_users"] and not set(first_users) & set(second_users)
    for row in result["rows"]:
        per_split = [next(r for r in split["rows"] if r["variant"] == row["variant"])["mae_n"]
                     for split in result["splits"]]
        assert row["mae_n_per_split"] == per_split
        assert row["mae_n"] == pytest.approx(sum(per_split) / 2)
        assert row["mae_n_sd"] == pytest.approx(abs(per_split[0] - per_split[1]) / 2 ** 0.5)
    assert "cold_mae_n" in result["rows"][0] and "full_vs_baseline_mae_reduction" in result["checks"]
    assert "mean over 2 splits" in (tmp_path / "ablation.md").read_text()
    full_model = checkpoint.load(tmp_path / "split-0" / "models" / "full__8_ch_anatomical.pt")
    assert result["config"]["steps"] == 2 and full_model.train_config["training"]["steps"] == 2

    # A different protocol is not mixed with stored splits: they are run again.
    log.clear()
    run_ablation(three_user_recordings, tmp_path, replace(config, calibration_steps=2), **{**quiet, "log": log.append})
    assert not any("reusing" in line for line in log)
    assert (tmp_path / "split-1" / "ablation.json").stat().st_mtime_ns != stamp


def test_more_splits_than_the_users_allow_are_refused(three_user_recordings, tmp_path):
    with pytest.raises(DatasetError, match="at least 5 users"):
        run_ablation(three_user_recordings, tmp_path, AblationConfig(held_out_users=2, splits=2), log=lambda _: None)
    with pytest.raises(ValueError, match="split 2 of 2"):
        AblationConfig(splits=2, only_split=2)


def test_unknown_variants_are_refused_with_the_choices():
    with pytest.raises(ValueError, match="no-spectrogram"):
        AblationConfig(variants=("full", "no-emg"))


def _rows(**maes):
    names = {"full": "full (8 ch anatomical)", "no_imu": "no IMU", "no_spec": "no spectrogram",
             "c4": "4 ch (mask)", "c2": "2 ch (mask)", "c1": "1 ch (mask)", "even": "8 ch even",
             "ridge": "classical RMS + ridge"}
    return [{"variant": names[key], "mae_n": value} for key, value in maes.items()]


def test_quality_checks_follow_the_paper_order():
    rows = _rows(full=0.30, no_imu=0.35, no_spec=0.40, c4=0.45, c2=0.5, c1=0.6, even=0.4, ridge=0.6)
    rows[0].update(cold_mae_n=0.8, user_only_mae_n=0.4)
    checks = quality_checks(rows)
    assert checks["full_beats_baseline_by_40pct"] and checks["full_vs_baseline_mae_reduction"] == pytest.approx(0.5)
    assert checks["order_full_lt_no_imu_lt_no_spectrogram"] and checks["order_8_gt_4_gt_2_gt_1_channels"]
    assert checks["anatomical_better_than_even"]
    assert checks["calibration_gap_closed"] == pytest.approx(1.25)

    swapped = quality_checks(_rows(full=0.30, no_imu=0.40, no_spec=0.35, c4=0.5, c2=0.45, c1=0.6, ridge=0.45))
    assert not swapped["full_beats_baseline_by_40pct"]
    assert not swapped["order_full_lt_no_imu_lt_no_spectrogram"]
    assert not swapped["order_8_gt_4_gt_2_gt_1_channels"]
    assert "anatomical_better_than_even" not in swapped
