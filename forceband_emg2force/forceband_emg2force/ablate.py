"""`forceband ablate`: the shape of the paper's tables (section 5.1, appendix C) on one dataset.

Protocol, the same for every variant (one code path: pretrain -> calibrate -> evaluate):
- users are split by a seeded shuffle into pre-training users and held-out users;
- each variant is pre-trained on every session with fingertip force of the pre-training users;
- for each held-out user it is calibrated on that user's calibration session(s) and evaluated on the
  user's other sessions with force; metrics pool the held-out users' samples.
Variants: full model, no IMU, no spectrogram branch, EMG channel masks (4, 2, 1 of the 8), the evenly
spaced 8-channel layout (its own recordings, same users and protocol) and the classical RMS + ridge
baseline. For the full model it also reports the pre-trained model applied cold (no calibration) and a
model trained from scratch on the held-out user's calibration data, for the calibration gap.
Pre-trained checkpoints are kept under OUT/models and resumed, so an interrupted ablation continues
(the ridge baseline is refitted each time: a closed-form fit takes seconds).
"""
import json
import pathlib
from dataclasses import asdict, dataclass, replace

import numpy as np

from forceband_emg2force.calibrate import CalibrationConfig, calibrate
from forceband_emg2force.checkpoint import ForceModel
from forceband_emg2force.data import DatasetError, select
from forceband_emg2force.evaluate import force_metrics, predict_recordings, write_report
from forceband_emg2force.model import ModelConfig
from forceband_emg2force.train import TrainConfig, pretrain
from forceband_emg2force.variants import VARIANT_KEYS, variants


@dataclass
class AblationConfig:
    steps: int = 1200
    calibration_steps: int = 300
    held_out_users: int = 2
    seed: int = 0
    threads: int = 2
    variants: tuple = VARIANT_KEYS
    """Which rows to run (keys of variants()); a subset is a quick look, the quality checks need them all."""

    def __post_init__(self):
        unknown = sorted(set(self.variants) - set(VARIANT_KEYS))
        if unknown or not self.variants:
            raise ValueError(f"unknown or no ablation variants {unknown}; choose from {', '.join(VARIANT_KEYS)}")


def split_users(recordings, held_out: int, seed: int):
    users = sorted({r.user_id for r in recordings})
    if len(users) < held_out + 1:
        raise DatasetError(f"the ablation needs at least {held_out + 1} users ({held_out} held out), "
                           f"found {len(users)}: {users}")
    order = np.random.default_rng(seed).permutation(len(users))
    test_users = sorted(users[i] for i in order[:held_out])
    return [u for u in users if u not in test_users], test_users


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_").lower()


def _pooled_metrics(pairs) -> dict:
    prediction = np.concatenate([p[:, r.valid] for r, p in pairs], axis=1)
    target = np.concatenate([r.force[:, r.valid] for r, _ in pairs], axis=1)
    return force_metrics(prediction, target)


def _held_out_evaluation(model: ForceModel, layout_recordings, test_users, calibration: CalibrationConfig,
                         calibrated_model=True):
    pairs = []
    for user in test_users:
        calibration_data = select(layout_recordings, users={user}, kinds={"calibration"}, with_force=True)
        test_data = [r for r in select(layout_recordings, users={user}, with_force=True) if r.kind != "calibration"]
        if not calibration_data or not test_data:
            raise DatasetError(f"held-out user {user} needs a calibration session and at least one other "
                               "session with fingertip force")
        user_model = calibrate(model, calibration_data, calibration) if calibrated_model else model
        pairs += predict_recordings(user_model, test_data)
    return pairs


def run_ablation(recordings, out_dir, config: AblationConfig = AblationConfig(), model_config: ModelConfig = None,
                 train_config: TrainConfig = None, log=print) -> dict:
    out_dir = pathlib.Path(out_dir)
    (out_dir / "models").mkdir(parents=True, exist_ok=True)
    model_config = model_config or ModelConfig()
    train_config = replace(train_config or TrainConfig(), steps=config.steps, seed=config.seed, threads=config.threads)
    calibration = CalibrationConfig(steps=config.calibration_steps, seed=config.seed, threads=config.threads)
    anatomical = select(recordings, layout="anatomical", with_force=True)
    if not anatomical:
        raise DatasetError("the ablation needs anatomical-layout sessions with fingertip force")
    train_users, test_users = split_users(anatomical, config.held_out_users, config.seed)
    log(f"pre-training users {train_users}; held-out users {test_users}")
    rows, reports = [], {}
    for variant in (v for v in variants() if v.key in config.variants):
        layout_recordings = select(recordings, layout=variant.layout, with_force=True)
        if not layout_recordings:
            log(f"skipping {variant.name}: no {variant.layout}-layout sessions (simulate with --layout both)")
            continue
        variant_config = replace(model_config, **(variant.overrides or {}))
        pretrain_data = select(layout_recordings, exclude_users=set(test_users))
        log(f"[{variant.name}] pre-training on {len(pretrain_data)} sessions")
        model = pretrain(pretrain_data, variant_config, train_config, out_dir / "models" / f"{_slug(variant.name)}.pt",
                         kind=variant.kind)
        pairs = _held_out_evaluation(model, layout_recordings, test_users, calibration)
        metrics = _pooled_metrics(pairs)
        row = {"variant": variant.name, "layout": variant.layout, "kind": variant.kind,
               "mae_n": metrics["mae_n"], "rmse_n": metrics["rmse_n"], "hand_mae_n": metrics["hand"]["mae_n"],
               "mean_pr_auc": metrics["mean_pr_auc"], "hand_pr_auc": metrics["hand"]["pr_auc"]}
        reports[variant.name] = metrics
        if variant.name.startswith("full"):
            write_report({**metrics, "model_kind": "emg2force", "users": test_users, "recordings": len(pairs)},
                         pairs, out_dir / "full_model_report")
            row["cold_mae_n"] = _pooled_metrics(_held_out_evaluation(model, layout_recordings, test_users,
                                                                     calibration, calibrated_model=False))["mae_n"]
            row["user_only_mae_n"] = _user_only_mae(layout_recordings, test_users, variant_config, train_config,
                                                    out_dir / "models")
        rows.append(row)
        log(f"[{variant.name}] MAE {row['mae_n']:.3f} N, RMSE {row['rmse_n']:.3f} N")
    result = {"config": asdict(config), "model": asdict(model_config), "train_users": train_users,
              "test_users": test_users, "rows": rows, "checks": quality_checks(rows), "metrics": reports}
    (out_dir / "ablation.json").write_text(json.dumps(result, indent=2) + "\n")
    (out_dir / "ablation.md").write_text(ablation_markdown(result))
    plot_ablation(rows, out_dir / "ablation.png")
    return result


def _user_only_mae(layout_recordings, test_users, model_config, train_config, models_dir) -> float:
    """A model trained from scratch on each held-out user's calibration data only (same step budget)."""
    pairs = []
    for user in test_users:
        calibration_data = select(layout_recordings, users={user}, kinds={"calibration"})
        test_data = [r for r in select(layout_recordings, users={user}) if r.kind != "calibration"]
        model = pretrain(calibration_data, model_config, train_config, models_dir / f"user_only_{_slug(user)}.pt")
        pairs += predict_recordings(model, test_data)
    return _pooled_metrics(pairs)["mae_n"]


def _row(rows, prefix):
    return next((r for r in rows if r["variant"].startswith(prefix)), None)


def quality_checks(rows) -> dict:
    """The issue's quality bar, evaluated on the measured rows (None where a row is missing)."""
    full, baseline = _row(rows, "full"), _row(rows, "classical")
    no_imu, no_spec, even = _row(rows, "no IMU"), _row(rows, "no spectrogram"), _row(rows, "8 ch even")
    channels = [_row(rows, f"{n} ch (mask)") for n in (1, 2, 4)] + [full]
    checks = {}
    if full and baseline:
        checks["full_vs_baseline_mae_reduction"] = 1.0 - full["mae_n"] / baseline["mae_n"]
        checks["full_beats_baseline_by_40pct"] = checks["full_vs_baseline_mae_reduction"] >= 0.4
    if full and no_imu and no_spec:
        checks["order_full_lt_no_imu_lt_no_spectrogram"] = full["mae_n"] < no_imu["mae_n"] < no_spec["mae_n"]
    if all(channels):
        maes = [c["mae_n"] for c in channels]
        checks["order_8_gt_4_gt_2_gt_1_channels"] = all(a > b for a, b in zip(maes, maes[1:]))
    if full and even:
        checks["anatomical_better_than_even"] = full["mae_n"] < even["mae_n"]
        checks["anatomical_vs_even_mae_reduction"] = 1.0 - full["mae_n"] / even["mae_n"]
    if full and "cold_mae_n" in full:
        gap = full["cold_mae_n"] - full["user_only_mae_n"]
        checks["calibration_gap_closed"] = (full["cold_mae_n"] - full["mae_n"]) / gap if gap > 0 else None
    return checks


def ablation_markdown(result: dict) -> str:
    lines = [f"# EMG2Force ablation (held-out users {', '.join(result['test_users'])}, after calibration)", "",
             "| variant | layout | MAE (N) | RMSE (N) | hand MAE (N) | mean PR AUC | hand PR AUC |",
             "|---|---|---|---|---|---|---|"]
    for row in result["rows"]:
        lines.append(f"| {row['variant']} | {row['layout']} | {row['mae_n']:.3f} | {row['rmse_n']:.3f} | "
                     f"{row['hand_mae_n']:.3f} | {row['mean_pr_auc']:.3f} | {row['hand_pr_auc']:.3f} |")
    full = _row(result["rows"], "full")
    if full and "cold_mae_n" in full:
        lines += ["", f"Calibration: pre-trained model applied cold MAE {full['cold_mae_n']:.3f} N, calibrated "
                  f"{full['mae_n']:.3f} N, trained from scratch on the user's calibration data "
                  f"{full['user_only_mae_n']:.3f} N."]
    lines += ["", "Quality checks:", ""]
    for key, value in result["checks"].items():
        shown = f"{value:.1%}" if isinstance(value, float) and ("reduction" in key or "gap" in key) else value
        lines.append(f"- {key}: {shown}")
    return "\n".join(lines) + "\n"


def plot_ablation(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(9, 4))
    names = [r["variant"] for r in rows]
    axis.bar(range(len(rows)), [r["mae_n"] for r in rows], color="tab:blue", label="MAE")
    axis.bar(range(len(rows)), [r["rmse_n"] for r in rows], color="tab:blue", alpha=0.3, label="RMSE")
    axis.set_xticks(range(len(rows)), names, rotation=30, ha="right")
    axis.set_ylabel("force error (N)")
    axis.set_title("EMG2Force ablation on held-out users after calibration")
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
