"""Training the flow-matching policy on an episode set (`forceband policy train`).

Deterministic with a seed: the batch, the augmentation, the flow noise and times and dropout are all drawn from
(seed, step, rank), so a run resumed from its checkpoint (which carries the optimiser and schedule state)
continues exactly as an uninterrupted one. CPU by default; CUDA when present (device: auto); several
processes when launched by torchrun (DistributedDataParallel, forceband_emg2force.train.Distributed), the
same script. Writes the checkpoint, a CSV log and a loss-curve PNG beside it.
"""
import csv
import math
import pathlib
import time

import numpy as np

from forceband_policy.configuration import PolicyConfig

LOG_COLUMNS = ["step", "loss", "loss_pose", "loss_grasp", "loss_force", "learning_rate", "samples_per_s"]


class TrainingError(ValueError):
    """Training cannot start: the output exists without --resume, or resuming would change the run."""


def log_paths(checkpoint_path) -> tuple:
    """(CSV log, loss-curve PNG) beside the checkpoint: policy.pt -> policy.log.csv, policy.loss.png."""
    path = pathlib.Path(checkpoint_path)
    return path.with_suffix(".log.csv"), path.with_suffix(".loss.png")


def _schedule(config: PolicyConfig):
    warmup = max(1, min(config.warmup_steps, config.steps // 5))

    def factor(step):
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, config.steps - warmup))))

    return factor


def plot_losses(log_path, png_path, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(log_path, newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows:
        return
    steps = [int(r["step"]) for r in rows]
    figure, axis = plt.subplots(figsize=(7, 4))
    for column in LOG_COLUMNS[1:5]:
        values = [float(r[column]) if r[column] else np.nan for r in rows]
        if np.isfinite(values).any():
            axis.plot(steps, values, label=column.replace("loss_", "") if column != "loss" else "weighted total",
                      linewidth=2 if column == "loss" else 1)
    axis.set_yscale("log")
    axis.set_xlabel("step")
    axis.set_ylabel("flow-matching loss (normalised units)")
    axis.set_title(title)
    axis.grid(True, which="both", alpha=0.3)
    axis.legend()
    figure.tight_layout()
    figure.savefig(png_path, dpi=100)
    plt.close(figure)


def train(frames, config: PolicyConfig, out_path, fps: int, token_layout: dict, resume: bool = False,
          quiet: bool = False, history: dict = None, stop_after: int = None):
    """Train on `frames` (data.Frames) and write the checkpoint to out_path; returns the PolicyCheckpoint.
    stop_after: end this run after that step with a resumable checkpoint (time-boxed or pre-emptible jobs)."""
    import torch
    from tqdm import tqdm

    from forceband_emg2force.train import Distributed
    from forceband_policy import checkpoint as checkpoint_io
    from forceband_policy.checkpoint import Policy, PolicyCheckpoint
    from forceband_policy.data import ChunkSampler, make_augmentation

    out_path = pathlib.Path(out_path)
    if out_path.exists() and not resume:
        raise TrainingError(f"{out_path} exists: pass --resume to continue training it, or choose another --out")
    height, width = frames.images.shape[1:3]
    if (height, width) != (config.image_height, config.image_width):
        raise TrainingError(f"the episodes' images are {height}x{width}, the config expects "
                            f"{config.image_height}x{config.image_width}")
    if config.variant == "binary":
        frames = frames.with_binary_grasp(config.binary_threshold)
    torch.set_num_threads(config.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    torch.manual_seed(config.seed)
    distributed = Distributed(config.device)
    try:
        num_tokens, token_dim = frames.tokens.shape[1:]
        policy = Policy(config, num_tokens, token_dim)
        policy.processor.fit(frames, config.chunk_size)
        start_step, training_state = 0, None
        if resume and out_path.exists():
            previous, training_state = checkpoint_io.load(out_path, token_layout=token_layout, with_training_state=True)
            if previous.config.resume_settings() != config.resume_settings():
                changed = sorted(k for k, v in config.resume_settings().items()
                                 if previous.config.resume_settings().get(k) != v)
                raise TrainingError(f"{out_path} was trained with other settings ({', '.join(changed)}); resume "
                                    "with its own configuration or choose another --out")
            if previous.fps != fps or previous.num_tokens != num_tokens:
                raise TrainingError(f"{out_path} was trained on other episodes ({previous.fps} fps, "
                                    f"{previous.num_tokens} tokens); choose another --out")
            policy.load_state_dict(previous.policy.state_dict())
            start_step = int(training_state["step"]) if training_state else config.steps
        policy.to(distributed.device)
        trained = PolicyCheckpoint(policy, fps, token_layout, num_tokens, frames.objects, dict(history or {}))
        network = distributed.wrap(policy)
        parameters = [p for p in policy.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(parameters, lr=config.learning_rate, weight_decay=config.weight_decay)
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, _schedule(config))
        if training_state is not None:
            optimizer.load_state_dict(training_state["optimizer"])
            scheduler.load_state_dict(training_state["scheduler"])
        sampler = ChunkSampler(frames, config)
        generator = torch.Generator()
        augment = make_augmentation(config, generator)
        log_path, png_path = log_paths(out_path)
        writer = log_file = None
        if distributed.is_main:
            fresh_log = start_step == 0 or not log_path.exists()
            log_file = open(log_path, "w" if fresh_log else "a", newline="")
            writer = csv.writer(log_file)
            if fresh_log:
                writer.writerow(LOG_COLUMNS)

        def save(step):
            trained.history.update(steps=step, samples=step * config.batch_size * distributed.world)
            checkpoint_io.save(out_path, trained, {"step": step, "optimizer": optimizer.state_dict(),
                                                   "scheduler": scheduler.state_dict()})

        network.train()
        recent, started = [], time.perf_counter()
        end = config.steps if stop_after is None else min(config.steps, stop_after)
        progress = tqdm(range(start_step, end), initial=start_step, total=config.steps,
                        desc=f"train {config.variant}", disable=quiet or not distributed.is_main, leave=False,
                        dynamic_ncols=True)
        try:
            for step in progress:
                step_seed = (config.seed * 1_000_003 + step) * 64 + distributed.rank
                torch.manual_seed(step_seed)
                generator.manual_seed(step_seed)
                batch = {k: v.to(distributed.device) for k, v in sampler.batch(step, config.batch_size,
                                                                                distributed.rank).items()}
                loss, terms = network(batch, augment)
                if not torch.isfinite(loss):
                    raise TrainingError(f"the loss became {loss.item()} at step {step + 1}; lower learning_rate")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(parameters, config.grad_clip_norm)
                optimizer.step()
                scheduler.step()
                recent.append({"loss": loss.item(), **{k: float(v) for k, v in terms.items()}})
                done = step + 1
                if done % config.log_every == 0 or done == config.steps:
                    rate = len(recent) * config.batch_size * distributed.world / (time.perf_counter() - started)
                    mean = {k: float(np.mean([r[k] for r in recent])) for k in recent[0]}
                    progress.set_postfix(loss=f"{mean['loss']:.4f}", samples_s=f"{rate:.0f}")
                    if writer is not None:
                        values = [f"{mean[k]:.6f}" if k in mean else "" for k in ("loss", "pose", "grasp", "force")]
                        writer.writerow([done] + values + [f"{scheduler.get_last_lr()[0]:.6g}", f"{rate:.1f}"])
                        log_file.flush()
                    recent, started = [], time.perf_counter()
                if distributed.is_main and (done % config.checkpoint_every == 0 or done == end):
                    save(done)
        finally:
            progress.close()
            if log_file is not None:
                log_file.close()
        if distributed.is_main:
            if not out_path.exists():  # zero steps: still a usable (untrained) checkpoint
                save(start_step)
            plot_losses(log_path, png_path, f"{config.variant} policy: {len(sampler.starts)} training frames")
        policy.eval()
        return trained
    finally:
        distributed.close()
