"""Evaluation as in paper section 5.2: force regression error and binary contact detection (BCD).

- MAE and RMSE in newtons: overall (every finger and sample), per finger, and hand-level (the total
  force of the hand, i.e. the sum over the five fingers).
- BCD at CONTACT_THRESHOLD_N (0.8 N): a finger is in contact when its measured force exceeds it; the
  predicted force is the score. PR AUC (average precision) and ROC AUC per finger and for the hand (in
  contact when any finger is; score = largest predicted finger force), each finger's prevalence, and the
  prevalence-matched random baseline (whose expected PR AUC is the prevalence).
Predictions come from the same overlapping-window blend used for labeling; samples the reader marked
invalid (a modality missing) are skipped.
"""
import json
import pathlib

import numpy as np

from forceband_driver.schema import CONTACT_THRESHOLD_N, FINGERS, SAMPLE_RATE_HZ

from forceband_emg2force.checkpoint import ForceModel
from forceband_emg2force.data import prepare
from forceband_emg2force.estimator import predict_recording


def mae(prediction, target) -> float:
    return float(np.mean(np.abs(np.asarray(prediction, np.float64) - target)))


def rmse(prediction, target) -> float:
    return float(np.sqrt(np.mean((np.asarray(prediction, np.float64) - target) ** 2)))


def precision_recall_curve(labels, scores):
    """Precision and recall at every distinct score threshold (highest first), starting at recall 0."""
    labels = np.asarray(labels, bool)
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    sorted_scores, sorted_labels = np.asarray(scores, np.float64)[order], labels[order]
    last_of_tie = np.r_[np.diff(sorted_scores) != 0, True]
    true_positives = np.cumsum(sorted_labels)[last_of_tie]
    predicted_positives = np.arange(1, labels.size + 1)[last_of_tie]
    positives = max(int(labels.sum()), 1)
    precision = np.r_[1.0, true_positives / predicted_positives]
    recall = np.r_[0.0, true_positives / positives]
    return precision, recall


def average_precision(labels, scores) -> float:
    """PR AUC as average precision: sum over thresholds of (recall step) x precision. NaN without positives."""
    if not np.any(labels):
        return float("nan")
    precision, recall = precision_recall_curve(labels, scores)
    return float(np.sum(np.diff(recall) * precision[1:]))


def roc_auc(labels, scores) -> float:
    """Probability that a random positive scores above a random negative (ties count half):
    the Mann-Whitney U statistic with average ranks. NaN when one class is absent."""
    labels = np.asarray(labels, bool)
    positives, negatives = int(labels.sum()), int((~labels).sum())
    if positives == 0 or negatives == 0:
        return float("nan")
    scores = np.asarray(scores, np.float64)
    order = np.argsort(scores, kind="stable")
    ranks = np.empty(scores.size)
    sorted_scores = scores[order]
    boundaries = np.r_[0, np.flatnonzero(np.diff(sorted_scores)) + 1, scores.size]
    for begin, end in zip(boundaries[:-1], boundaries[1:]):
        ranks[order[begin:end]] = 0.5 * (begin + end - 1) + 1.0
    return float((ranks[labels].sum() - positives * (positives + 1) / 2.0) / (positives * negatives))


def _contact_metrics(labels, scores) -> dict:
    prevalence = float(np.mean(labels)) if labels.size else float("nan")
    return {"prevalence": prevalence, "pr_auc": average_precision(labels, scores), "roc_auc": roc_auc(labels, scores),
            "random_pr_auc": prevalence}


def force_metrics(prediction: np.ndarray, target: np.ndarray, threshold: float = CONTACT_THRESHOLD_N) -> dict:
    """prediction, target: (5, n) newtons on the same (valid) samples -> the metrics dict of the report."""
    prediction, target = np.asarray(prediction, np.float64), np.asarray(target, np.float64)
    if prediction.shape != target.shape or prediction.shape[0] != len(FINGERS):
        raise ValueError(f"prediction {prediction.shape} and target {target.shape} must both be (5, n)")
    per_finger = {}
    for row, finger in enumerate(FINGERS):
        per_finger[finger] = {"mae_n": mae(prediction[row], target[row]), "rmse_n": rmse(prediction[row], target[row]),
                              **_contact_metrics(target[row] > threshold, prediction[row])}
    hand_prediction, hand_target = prediction.sum(axis=0), target.sum(axis=0)
    hand = {"mae_n": mae(hand_prediction, hand_target), "rmse_n": rmse(hand_prediction, hand_target),
            **_contact_metrics((target > threshold).any(axis=0), prediction.max(axis=0))}
    return {"samples": int(prediction.shape[1]), "threshold_n": threshold,
            "mae_n": mae(prediction, target), "rmse_n": rmse(prediction, target),
            "mean_pr_auc": float(np.nanmean([per_finger[f]["pr_auc"] for f in FINGERS])),
            "per_finger": per_finger, "hand": hand}


def predict_recordings(model: ForceModel, recordings, hop: int = None) -> list:
    """[(recording, predicted (5, N))] with the model's own preprocessing."""
    for recording in recordings:
        model.check_channels(recording.channel_names)
    prepared = prepare(recordings, model.preprocessor)
    return [(p.source, predict_recording(model, p.x, hop)) for p in prepared]


def evaluate(model: ForceModel, recordings, hop: int = None):
    """-> (metrics dict, [(recording, prediction)]) over every recording that has fingertip force."""
    with_force = [r for r in recordings if r.force is not None]
    if not with_force:
        raise ValueError("none of the recordings has fingertip force to evaluate against")
    predictions = predict_recordings(model, with_force, hop)
    prediction = np.concatenate([p[:, r.valid] for r, p in predictions], axis=1)
    target = np.concatenate([r.force[:, r.valid] for r, _ in predictions], axis=1)
    metrics = force_metrics(prediction, target)
    metrics["recordings"] = len(with_force)
    metrics["users"] = sorted({r.user_id for r in with_force})
    metrics["model_kind"] = model.kind
    return metrics, predictions


def markdown_table(metrics: dict) -> str:
    lines = ["| | MAE (N) | RMSE (N) | PR AUC | ROC AUC | random PR AUC | prevalence |",
             "|---|---|---|---|---|---|---|"]
    rows = [(finger, metrics["per_finger"][finger]) for finger in FINGERS] + [("hand", metrics["hand"])]
    for name, values in rows:
        lines.append(f"| {name} | {values['mae_n']:.3f} | {values['rmse_n']:.3f} | {values['pr_auc']:.3f} | "
                     f"{values['roc_auc']:.3f} | {values['random_pr_auc']:.3f} | {values['prevalence']:.1%} |")
    lines.append(f"| **all fingers** | **{metrics['mae_n']:.3f}** | **{metrics['rmse_n']:.3f}** | "
                 f"{metrics['mean_pr_auc']:.3f} (mean) | | | |")
    return "\n".join(lines) + "\n"


def plot_traces(predictions, path, seconds: float = 20.0):
    """Predicted vs measured force per finger over the most active stretch of the first recording."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recording, prediction = predictions[0]
    length = min(recording.num_samples, int(seconds * SAMPLE_RATE_HZ))
    activity = np.convolve(recording.force.sum(axis=0), np.ones(length), mode="valid")
    start = int(np.argmax(activity)) if activity.size else 0
    time = (start + np.arange(length)) / SAMPLE_RATE_HZ
    figure, axes = plt.subplots(len(FINGERS), 1, sharex=True, figsize=(10, 8))
    for row, (axis, finger) in enumerate(zip(axes, FINGERS)):
        axis.plot(time, recording.force[row, start:start + length], color="black", lw=1.0, label="measured")
        axis.plot(time, prediction[row, start:start + length], color="tab:red", lw=1.0, label="EMG2Force")
        axis.axhline(CONTACT_THRESHOLD_N, color="grey", lw=0.5, ls="--")
        axis.set_ylabel(f"{finger} (N)")
    axes[0].legend(loc="upper right")
    axes[0].set_title(f"{recording.user_id} {recording.name}: predicted vs measured fingertip force")
    axes[-1].set_xlabel("time (s)")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def plot_pr_curves(predictions, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prediction = np.concatenate([p[:, r.valid] for r, p in predictions], axis=1)
    target = np.concatenate([r.force[:, r.valid] for r, _ in predictions], axis=1)
    figure, axis = plt.subplots(figsize=(6, 5))
    for row, finger in enumerate(FINGERS):
        labels = target[row] > CONTACT_THRESHOLD_N
        if not labels.any():
            continue
        precision, recall = precision_recall_curve(labels, prediction[row])
        line, = axis.plot(recall, precision, lw=1.2,
                          label=f"{finger} (AP {average_precision(labels, prediction[row]):.2f})")
        axis.axhline(labels.mean(), color=line.get_color(), lw=0.6, ls=":")
    axis.set_xlabel("recall")
    axis.set_ylabel("precision")
    axis.set_title(f"Contact detection at {CONTACT_THRESHOLD_N} N (dotted: random baseline)")
    axis.legend(loc="lower left")
    axis.set_xlim(0, 1)
    axis.set_ylim(0, 1.02)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def write_report(metrics: dict, predictions, out_dir) -> dict:
    """report.json, report.md, traces.png and pr_curves.png in out_dir; returns their paths."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"json": out_dir / "report.json", "markdown": out_dir / "report.md",
             "traces": out_dir / "traces.png", "pr_curves": out_dir / "pr_curves.png"}
    paths["json"].write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    paths["markdown"].write_text(f"# EMG2Force evaluation ({metrics['model_kind']}, users "
                                 f"{', '.join(metrics['users'])}, {metrics['samples']} samples)\n\n"
                                 + markdown_table(metrics))
    plot_traces(predictions, paths["traces"])
    plot_pr_curves(predictions, paths["pr_curves"])
    return paths
