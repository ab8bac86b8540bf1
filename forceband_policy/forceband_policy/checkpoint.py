"""Self-sufficient policy checkpoints: configuration, variant, fps, token layout, the objects trained on, the
normalisation statistics and the weights (both in one state dict), and the optimiser state for resuming.
Written atomically; loading refuses another format, a token layout other than this build's, or a variant
other than the one asked for, with a message that says what to do."""
import pathlib
from dataclasses import dataclass, field

import torch

from forceband_retarget.tokens import TOKEN_LAYOUT

from forceband_policy.configuration import ConfigError, PolicyConfig
from forceband_policy.model import FlowMatchingPolicy
from forceband_policy.processor import PolicyProcessor

FORMAT = "forceband-policy/5"
"""5: the planar symmetric log (config.planar_log_scale_m: what the action statistics are taken over); 4: the
earlier state among the inputs (config.history_steps: the relation features' width); 3: the training
episodes' T_base_scene rotation among the processor's buffers (object-relative chunks, the scene check); 2:
relative chunk positions and the relation token. Older checkpoints are refused."""


class CheckpointError(ValueError):
    """A policy checkpoint that is missing, unreadable, or does not fit the graph it is loaded into."""


class Policy(torch.nn.Module):
    """The processor (normalisation buffers) and the network, saved and loaded together."""

    def __init__(self, config: PolicyConfig, num_tokens: int, token_dim: int, dinov3_backbone_config: dict = None):
        super().__init__()
        self.config = config
        self.processor = PolicyProcessor(config, num_tokens)
        self.network = FlowMatchingPolicy(config, num_tokens, token_dim, dinov3_backbone_config)

    def forward(self, batch: dict, augment=None):
        """Training loss of a raw batch (ChunkSampler.batch): (loss, {component: loss})."""
        observation = self.processor.preprocess(batch["image"], batch["tokens"], batch["state"], batch["past_state"],
                                                augment)
        targets = self.processor.action_targets(batch["action"], batch["tokens"], batch["state"])
        return self.network(observation, targets, batch["mask"])

    @torch.no_grad()
    def predict(self, image, tokens, state, past_state, noise):
        """Raw observation tensors (B, ...), the states history_steps earlier (B, 11) and noise (B, K, 11) -> raw
        action chunks (B, K, 11)."""
        observation = self.processor.preprocess(image, tokens, state, past_state)
        return self.processor.postprocess(self.network.sample(observation, noise), tokens, state)


@dataclass
class PolicyCheckpoint:
    policy: Policy
    fps: int
    token_layout: dict
    num_tokens: int
    objects: list = field(default_factory=list)
    history: dict = field(default_factory=dict)

    @property
    def config(self) -> PolicyConfig:
        return self.policy.config

    @property
    def variant(self) -> str:
        return self.policy.config.variant


def save(path, checkpoint: PolicyCheckpoint, training_state: dict = None):
    policy = checkpoint.policy
    payload = {"format": FORMAT, "config": policy.config.to_dict(), "variant": policy.config.variant,
               "fps": int(checkpoint.fps), "token_layout": checkpoint.token_layout,
               "num_tokens": int(checkpoint.num_tokens), "objects": list(checkpoint.objects),
               "history": checkpoint.history, "dinov3_config": policy.network.dinov3_backbone_config(),
               "state_dict": {k: v.detach().cpu() for k, v in policy.state_dict().items()},
               "training_state": training_state}
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    torch.save(payload, temporary)
    temporary.replace(path)


def load(path, variant: str = None, token_layout: dict = None, with_training_state: bool = False):
    """-> PolicyCheckpoint (and the training state when asked). `variant`: refuse another one;
    `token_layout`: the layout the caller builds tokens with (default: this build's TOKEN_LAYOUT)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"policy checkpoint {path} does not exist; train one with `forceband policy train`")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for a truncated or foreign file
        raise CheckpointError(f"{path} is not a readable policy checkpoint ({type(error).__name__}: {error})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else None
        raise CheckpointError(f"{path} is not a policy checkpoint of format {FORMAT} (found {found!r}); "
                              "retrain it with `forceband policy train`")
    expected_layout = TOKEN_LAYOUT if token_layout is None else token_layout
    if payload["token_layout"] != expected_layout:
        raise CheckpointError(
            f"{path} was trained on tokens of another layout than the graph builds (checkpoint: "
            f"{payload['token_layout']!r}; here: {expected_layout!r}); retrain it on episodes retargeted with "
            "this version of forceband_retarget")
    if variant is not None and payload["variant"] != variant:
        raise CheckpointError(f"{path} is a {payload['variant']!r} policy, but a {variant!r} policy is asked for; "
                              f"pass a checkpoint trained with `--variant {variant}`")
    try:
        config = PolicyConfig.from_dict(payload["config"], f"{path} config")
    except ConfigError as error:
        raise CheckpointError(str(error)) from None
    policy = Policy(config, payload["num_tokens"], expected_layout["token_dim"], payload.get("dinov3_config"))
    try:
        policy.load_state_dict(payload["state_dict"])
    except RuntimeError as error:
        raise CheckpointError(f"{path}: weights do not fit its configuration ({error})") from None
    policy.eval()
    checkpoint = PolicyCheckpoint(policy, payload["fps"], payload["token_layout"], payload["num_tokens"],
                                  payload.get("objects", []), payload.get("history", {}))
    if with_training_state:
        return checkpoint, payload.get("training_state")
    return checkpoint
