"""`forceband train | calibrate | evaluate | ablate | label`: the EMG2Force jobs on the command line.
Heavy imports (torch, the dataset reader) happen inside the handlers so `forceband --help` stays fast."""
import json
import pathlib
import sys

from forceband_driver.forceband_cli import non_negative_int, positive_int

from forceband_emg2force.defaults import DEFAULT_THREADS
from forceband_emg2force.variants import VARIANT_KEYS


def _fail(command: str, error) -> int:
    """Bad input (a missing or unfit checkpoint, an unreadable dataset or bag): one line, exit code 2 as every
    other forceband command."""
    print(f"forceband {command}: {error}", file=sys.stderr)
    return 2


def _show_warnings(command: str):
    """The readers' and trainers' warnings (metadata assumed, sessions left out, short calibration) on
    stderr as `forceband COMMAND: warning: ...`."""
    import logging

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"forceband {command}: warning: %(message)s"))
    for name in ("forceband_bags", "forceband_emg2force"):
        logger = logging.getLogger(name)
        logger.handlers = [handler]
        logger.setLevel(logging.WARNING)
        logger.propagate = False


def _user_errors():
    from forceband_emg2force.checkpoint import CheckpointError
    from forceband_emg2force.data import DatasetError
    from forceband_emg2force.label import LabelError

    return (CheckpointError, DatasetError, LabelError, ValueError, FileNotFoundError, RuntimeError)


def _layout_recordings(recordings, layout):
    """Keep one electrode layout: the one asked for, or the only one present."""
    from forceband_emg2force.data import DatasetError, select

    layouts = sorted({r.layout for r in recordings})
    if layout is None:
        if len(layouts) > 1:
            raise DatasetError(f"the data mixes electrode layouts {layouts}; choose one with --layout")
        return recordings
    chosen = select(recordings, layout=layout)
    if not chosen:
        raise DatasetError(f"no {layout}-layout sessions in the data (layouts present: {layouts})")
    return chosen


def _train(args) -> int:
    _show_warnings("train")
    try:
        from forceband_emg2force.data import load_recordings, select
        from forceband_emg2force.train import load_config, pretrain

        model_config, train_config = load_config(args.config)
        overrides = {k: v for k, v in (("steps", args.steps), ("seed", args.seed), ("threads", args.threads),
                                       ("device", args.device)) if v is not None}
        if overrides:
            from dataclasses import replace

            train_config = replace(train_config, **overrides)
        recordings = _layout_recordings(load_recordings(args.data, user_id=args.user_id), args.layout)
        recordings = select(recordings, exclude_users=set(args.exclude_user or ()))
        log_path = pathlib.Path(str(args.out) + ".log.csv")
        model = pretrain(recordings, model_config, train_config, args.out, kind="ridge" if args.baseline else "emg2force",
                         resume=not args.fresh, log_path=log_path, stop_after=args.stop_after,
                         progress=not args.quiet)
    except _user_errors() as error:
        return _fail("train", error)
    users = model.history[0]["users"]
    print(f"wrote {args.out} ({model.kind}, {model.sample_rate:g} Hz, channels {','.join(model.channel_names)}, "
          f"mains notch {'/'.join(f'{m:g}' for m in model.preprocessor.filter_config.mains_hz) or 'none'} Hz, "
          f"users {','.join(users)}); training log {log_path}")
    return 0


def _calibrate(args) -> int:
    _show_warnings("calibrate")
    try:
        from forceband_emg2force import checkpoint
        from forceband_emg2force.calibrate import CalibrationConfig, calibrate
        from forceband_emg2force.data import DatasetError, load_recordings, select

        config = CalibrationConfig(steps=args.steps, trainable=args.trainable, threads=args.threads,
                                   learning_rate=args.learning_rate, refit_normalisation=not args.keep_normalisation)
        model = checkpoint.load(args.model)
        everything = load_recordings(args.data, user_id=args.user_id or args.user)
        recordings = select(everything, users={args.user} if args.user else None, with_force=True)
        if args.kind != "any":
            recordings = select(recordings, kinds={args.kind})
        users = sorted({r.user_id for r in recordings})
        if not recordings:
            kinds = sorted({r.kind for r in select(everything, with_force=True)})
            raise DatasetError(f"no {args.kind} sessions with fingertip force in {', '.join(args.data)}"
                               + (f" (sessions with force are of kind {', '.join(kinds)}: pass --kind any to use them)"
                                  if kinds else ""))
        if len(users) > 1:
            raise DatasetError(f"the data holds several users {users}: calibrate one at a time with --user")
        calibrated = calibrate(model, recordings, config, progress=not args.quiet)
        checkpoint.save(args.out, calibrated)
    except _user_errors() as error:
        return _fail("calibrate", error)
    entry = calibrated.history[-1]
    chosen = entry["chosen"]
    detail = (f", {entry['trainable_tensors']} tensors fine-tuned for {entry['best_step']} steps"
              if chosen.startswith("finetune") else "")
    print(f"wrote {args.out}: calibrated for {users[0]} on {entry['minutes']} min ({model.kind}: {chosen}{detail})")
    print(f"chosen because: {entry['reason']}")
    return 0


def _evaluate(args) -> int:
    _show_warnings("evaluate")
    try:
        from forceband_emg2force import checkpoint
        from forceband_emg2force.data import DatasetError, load_recordings, select
        from forceband_emg2force.evaluate import evaluate, markdown_table, save_predictions, write_report
        from forceband_emg2force.train import configure_threads

        configure_threads(args.threads)
        model = checkpoint.load(args.model)
        recordings = select(load_recordings(args.data, user_id=args.user_id),
                            users=set(args.user) if args.user else None, with_force=True)
        if not args.include_calibration:
            recordings = [r for r in recordings if r.kind != "calibration"]
        if not recordings:
            raise DatasetError("no sessions with fingertip force to evaluate on (calibration sessions are skipped "
                               "unless --include-calibration)")
        metrics, predictions, causal = evaluate(model, recordings, causal=not args.offline_only, return_causal=True)
        paths = write_report(metrics, predictions, args.report) if args.report else None
        saved = save_predictions(predictions, args.save_predictions, causal) if args.save_predictions else None
    except _user_errors() as error:
        return _fail("evaluate", error)
    print(markdown_table(metrics))
    if paths:
        print("report: " + ", ".join(str(p) for p in paths.values()))
    if saved:
        print(f"predictions: {saved}")
    return 0


def _ablate(args) -> int:
    try:
        from forceband_emg2force.ablate import AblationConfig, ablation_markdown, run_ablation
        from forceband_emg2force.data import load_recordings
        from forceband_emg2force.train import load_config

        model_config, train_config = load_config(args.config)
        budgets = {k: v for k, v in (("steps", args.steps), ("calibration_steps", args.calibration_steps))
                   if v is not None}
        config = AblationConfig(**budgets, held_out_users=args.held_out, seed=args.seed, threads=args.threads,
                                variants=tuple(args.variants), splits=args.splits, only_split=args.split)
        result = run_ablation(load_recordings(args.data), args.out, config, model_config, train_config,
                              log=lambda text: print(text, file=sys.stderr))
    except _user_errors() as error:
        return _fail("ablate", error)
    print(ablation_markdown(result))
    out = pathlib.Path(args.out)
    if args.splits > 1 and args.split is None:
        print(f"written: {out}/ablation.md, ablation.json, ablation.png (the mean); each split in {out}/split-K/")
    else:
        out = out / f"split-{args.split}" if args.splits > 1 else out
        print(f"written: {out}/ablation.md, ablation.json, ablation.png, full_model_report/")
    return 0


def _label(args) -> int:
    try:
        from forceband_bags.collection import CollectError, label_requests
        from forceband_emg2force import checkpoint
        from forceband_emg2force.label import label_bag
        from forceband_emg2force.train import configure_threads

        configure_threads(max(1, args.threads - 1))
        model = checkpoint.load(args.model)
        for in_bag, out_bag in label_requests(args.in_bag, args.out_bag):
            summary = label_bag(in_bag, out_bag, model, hop=args.hop, progress=not args.quiet, mains_hz=args.mains)
            print(json.dumps({k: summary[k] for k in ("blocks", "samples", "gaps", "mains_hz", "mains_source")}))
            print(f"wrote {out_bag} with /forceband/finger_forces for {summary['samples']} EMG samples")
    except (*_user_errors(), CollectError) as error:
        return _fail("label", error)
    return 0


def register(subparsers):
    train = subparsers.add_parser(
        "train", help="pre-train EMG2Force (or the RMS+ridge baseline) on a multi-user dataset",
        description="Pre-trains EMG2Force on every session with fingertip force under --data. Resumes from --out "
        "when it exists (same config), deterministic for a seed, CPU by default, CUDA when present; launch with "
        "`torchrun --nproc_per_node K $(which forceband) train ...` for DistributedDataParallel. Writes a "
        "self-contained checkpoint (config, preprocessing, channel names) and a CSV training log beside it.")
    train.add_argument("--data", required=True, nargs="+", help="dataset directory (or bag directories)")
    train.add_argument("--out", required=True, help="checkpoint to write (and resume from)")
    train.add_argument("--config", help="YAML with `model:` and `training:` sections "
                       "(default: forceband_emg2force/config/train_default.yaml values)")
    train.add_argument("--layout", help="electrode layout to train on when the data holds several")
    train.add_argument("--exclude-user", action="append", help="leave this user out (repeatable), e.g. for testing")
    train.add_argument("--baseline", action="store_true", help="fit the classical RMS envelope + ridge baseline instead")
    train.add_argument("--steps", type=non_negative_int, help="override training.steps")
    train.add_argument("--seed", type=int, help="override training.seed")
    train.add_argument("--threads", type=positive_int,
                       help=f"CPU threads (override training.threads, default {DEFAULT_THREADS})")
    train.add_argument("--device", choices=("auto", "cpu", "cuda"), help="override training.device")
    train.add_argument("--fresh", action="store_true", help="start over even if --out exists")
    train.add_argument("--stop-after", type=positive_int, metavar="STEP",
                       help="end this run after STEP with a resumable checkpoint (for time-boxed jobs)")
    train.add_argument("--user-id", help="user of bags whose session metadata does not say (default: the folder "
                       "below --data, with a warning)")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(func=_train)

    calibrate = subparsers.add_parser(
        "calibrate", help="adapt a pre-trained checkpoint to one user (the ~15-minute calibration)",
        description="Chooses between the model as it is, the per-channel EMG scale refitted, or a fine-tuning "
        "(all layers pulled toward the pre-trained weights, or only the input stems, encoder norms and force "
        "head; both early-stopped) by holding out the session's isolated finger presses while fitting on its "
        "pinches and grips, and the other way round (the last 20%% in time when it lacks either kind). Only a "
        "candidate no worse than the uncalibrated model on both is chosen, and it is refitted on all the data. "
        "Says what it chose and why; warns below 15 minutes of calibration data. A ridge baseline checkpoint "
        "is kept or refitted by the same test.")
    calibrate.add_argument("--model", required=True, help="pre-trained checkpoint")
    calibrate.add_argument("--data", required=True, nargs="+", help="the user's calibration bag(s) or a directory")
    calibrate.add_argument("--out", required=True, help="user checkpoint to write")
    calibrate.add_argument("--user", help="user_id to use when the data holds several users")
    calibrate.add_argument("--kind", default="calibration", choices=("calibration", "pretrain", "any"),
                           help="session_kind to calibrate on (default calibration)")
    calibrate.add_argument("--steps", type=non_negative_int, default=300,
                           help="most fine-tuning steps per candidate; early stopping ends sooner (default 300)")
    calibrate.add_argument("--trainable", default="auto", choices=("auto", "all", "input_and_head"),
                           help="fine-tunings to try: auto (both, the default), or only one of them")
    calibrate.add_argument("--learning-rate", type=float, default=1e-3, help="fine-tuning learning rate (default 1e-3)")
    calibrate.add_argument("--keep-normalisation", action="store_true",
                           help="keep the checkpoint's normalisation statistics instead of refitting them")
    calibrate.add_argument("--threads", type=positive_int, default=DEFAULT_THREADS,
                           help=f"CPU threads (default {DEFAULT_THREADS})")
    calibrate.add_argument("--user-id", help="user of bags whose session metadata does not say (default: --user, "
                           "else the folder name, with a warning)")
    calibrate.add_argument("--quiet", action="store_true", help="no progress bar")
    calibrate.set_defaults(func=_calibrate)

    evaluate = subparsers.add_parser(
        "evaluate", help="MAE/RMSE/r per finger and hand, offline and live-equivalent, contact PR/ROC AUC at 0.8 N",
        description="Evaluates a checkpoint on every session with fingertip force under --data, calibration "
        "sessions excluded; a session with other channels or another sample rate than the checkpoint's is an "
        "error. Prints a markdown table with the offline figures (overlapping windows blended, as labeling) and "
        "the live-equivalent causal ones (windows ending at each sample, as emg2force_node); --report DIR also "
        "writes report.json, report.md, traces.png (predicted vs measured) and pr_curves.png.")
    evaluate.add_argument("--model", required=True, help="checkpoint (usually a calibrated user checkpoint)")
    evaluate.add_argument("--data", required=True, nargs="+", help="dataset directory or bag directories")
    evaluate.add_argument("--report", help="directory for the JSON/markdown report and PNG plots")
    evaluate.add_argument("--user", action="append", help="only this user_id (repeatable)")
    evaluate.add_argument("--include-calibration", action="store_true", help="also evaluate calibration sessions")
    evaluate.add_argument("--save-predictions", metavar="FILE.npz",
                          help="write measured and predicted (offline and causal) forces per session to this .npz")
    evaluate.add_argument("--offline-only", action="store_true",
                          help="skip the live-equivalent figures (a window every 0.1 s: 25 times the offline "
                          "figure's model time; from the live node's inference time, under a minute per 10 "
                          "minutes of data on one CPU core)")
    evaluate.add_argument("--user-id", help="user of bags whose session metadata does not say")
    evaluate.add_argument("--threads", type=positive_int, default=DEFAULT_THREADS,
                          help=f"CPU threads (default {DEFAULT_THREADS})")
    evaluate.set_defaults(func=_evaluate)

    ablate = subparsers.add_parser(
        "ablate", help="the paper's ablation tables on one dataset (channels, layout, branches, baseline)",
        description="Pre-trains, calibrates on held-out users and evaluates: full model, no IMU, no spectrogram, "
        "4/2/1-channel masks, the even 8-channel layout (its own sessions: simulate with --layout both) and the "
        "RMS+ridge baseline, plus the cold and user-only references for calibration. One table out.")
    ablate.add_argument("--data", required=True, nargs="+", help="dataset directory")
    ablate.add_argument("--out", default="ablation", help="output directory (default ./ablation)")
    ablate.add_argument("--config", help="YAML with `model:` and `training:` sections")
    ablate.add_argument("--steps", type=positive_int,
                        help="pre-training steps per variant (default: training.steps of --config or of "
                        "train_default.yaml)")
    ablate.add_argument("--calibration-steps", type=non_negative_int,
                        help="calibration steps per held-out user (default: as `forceband calibrate`)")
    ablate.add_argument("--held-out", type=positive_int, default=2, help="held-out users (default 2)")
    ablate.add_argument("--seed", type=int, default=0, help="seeds the user shuffle and training (default 0)")
    ablate.add_argument("--splits", type=positive_int, default=1,
                        help="repeat on this many disjoint groups of held-out users (OUT/split-K) and report the "
                        "mean and spread per row; the held-out user differences are larger than most branch "
                        "differences, so quote figures from several splits (default 1)")
    ablate.add_argument("--split", type=non_negative_int,
                        help="run only split K of --splits (finished splits are reused: run each split in its "
                        "own process, then once more without --split to aggregate)")
    ablate.add_argument("--threads", type=positive_int, default=DEFAULT_THREADS,
                        help=f"CPU threads (default {DEFAULT_THREADS})")
    ablate.add_argument("--variants", nargs="+", choices=VARIANT_KEYS, default=list(VARIANT_KEYS),
                        help="rows to run (default all; the quality checks need all of them)")
    ablate.set_defaults(func=_ablate)

    label = subparsers.add_parser(
        "label", help="add estimated /forceband/finger_forces to a demonstration bag (new bag, input untouched)",
        description="Streams IN_BAG, copies every message into OUT_BAG and adds one FingerForces block per EMG "
        "block (same stamp and sample indices), blending overlapping 5-s windows so there are no seams.")
    label.add_argument("in_bag", help="recorded demonstration bag, or a `forceband collect` session folder: every "
                       "kept or partial episode is labeled into OUT_BAG/<episode> (default SESSION/labeled), "
                       "episodes labeled already are kept (never modified)")
    label.add_argument("out_bag", nargs="?", help="new bag to write (must not exist); for a session, the folder")
    label.add_argument("--model", required=True, help="the user's calibrated checkpoint")
    label.add_argument("--hop", type=positive_int,
                       help="samples between windows (default: 4/5 of a window, i.e. 1 s of cross-fade)")
    label.add_argument("--threads", type=positive_int, default=DEFAULT_THREADS,
                       help=f"CPU threads (default {DEFAULT_THREADS}): one reads the bag, the model gets the rest "
                       "(at least one; on 2 cores a second torch thread beside the reader measured 23%% slower)")
    label.add_argument("--mains", type=float, choices=(0.0, 50.0, 60.0), default=0.0,
                       help="mains to notch: 50 or 60; 0 (default) = the bag's session metadata, else detected from "
                       "its first seconds of EMG, else the checkpoint's")
    label.add_argument("--quiet", action="store_true", help="no progress bar")
    label.set_defaults(func=_label)
