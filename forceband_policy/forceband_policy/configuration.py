"""The policy's one configuration: model, flow matching, loss weights, augmentation and training, saved into
every checkpoint and loadable from YAML (`forceband policy train --config`, see config/train_default.yaml).

Action layout a_t = [p (3); r6D (6); g; f] (the columns of EndEffectorAction and of the episode set's
`action` and `observation.state`). The three variants share every line of code except what the action head
is trained on and emits:
  force       [p; r6D; g; f], the paper's policy
  continuous  g a continuous aperture, f masked out of the loss and emitted as 0 (position-controlled gripper)
  binary      g trained on its open/close threshold and emitted as 0 or 1, f as for continuous
"""
import dataclasses
import pathlib
from dataclasses import dataclass, field

VARIANTS = ("force", "continuous", "binary")
POSITION_FRAMES = ("relative", "object", "absolute")
ENCODERS = ("cnn", "dinov3")
TIME_DISTRIBUTIONS = ("beta", "uniform")
DEVICES = ("auto", "cpu", "cuda")

ACTION_DIM = 11
POSITION = slice(0, 3)
ROTATION_6D = slice(3, 9)
GRASP = 9
FORCE = 10
COMPONENT_COLUMNS = {"pose": tuple(range(0, 9)), "grasp": (GRASP,), "force": (FORCE,)}
"""Loss components (paper section 4: per-component weights for pose, grasp and force)."""

CNN_STEM_STRIDE = 4


class ConfigError(ValueError):
    """A configuration value the policy cannot be built or trained with; the message says what to change."""


@dataclass
class PolicyConfig:
    variant: str = "force"

    chunk_size: int = 50
    """K: action steps predicted per chunk (paper: 50, i.e. 5 s at 10 frames/s)."""
    n_action_steps: int = 10
    """Receding horizon: steps of a chunk executed before re-planning. 10 steps = 1 s at 10 fps: short enough
    to react to the object moving in the grasp or a changed contact force within a second, long enough that a
    chunk is consistent (fewer switches between modes of the action distribution than re-planning every
    step); inference (~20 ms) is far inside that second, and the force controller closes the fast loop."""

    history_steps: int = 10
    """The state observed this many frames earlier (at the previous re-plan with the default n_action_steps) is
    an input beside the current one: how far the hand moved over that second, and the grip and force it had
    (PolicyProcessor.relation_features). A single frame cannot tell a hand at rest from one passing through the
    same point at speed, nor a held object before its squeeze from one after it; sampled from both, a policy
    blends their futures. A multiple of n_action_steps, so that it is the observation of an earlier re-plan;
    0 = the current frame only. Measured on the reduced Table-2 true-force set (30 demonstrations,
    table2_small_policy.yaml, 1500 steps, 40 sim-eval layouts, lead-in skipped): 29 of 40 trials gripped the
    object with it (7 placed), 20 without (7 placed) (forceband_policy/README.md)."""

    action_positions: str = "object"
    """object: a chunk's positions are offsets from the tracked object observed at its start
    (PolicyProcessor.action_origin), so the grasp point is near one point whatever the placement; relative:
    offsets from the TCP position observed at its start (UMI's relative trajectories); absolute: positions in
    the base frame. Absolute positions make the network learn the map from every placement to its grasp point,
    which 15 placements do not pin down to the jaws' few-millimetre tolerance; relative and object offsets are
    differences of token rows, the same function wherever the object lies. Object is the default: on 40 layouts
    (60 true-force demonstrations per object, table2_small_policy.yaml, 1500 steps) 4 pick-and-places against 0
    for relative, a lead within noise (forceband_policy/README.md). Rotations, g and f stay absolute (the grasp
    yaw is the object's yaw, read off its token)."""

    planar_log_scale_m: float = 0.02
    """> 0: the flow works on a chunk's table-plane positions (in the action frame) through the symmetric log
    sign(x) * ln(1 + |x| / this) before range normalisation (DreamerV3's symlog), so that millimetres near the
    action frame's origin (the grasp point, with object offsets) weigh in the loss as centimetres across the
    table do; range-normalised metres give the jaws' few millimetres 1 % of a unit. 0 = linear. Measured on the
    reduced Table-2 true-force set (30 demonstrations, table2_small_policy.yaml, 1500 steps, the 40 layouts of
    sim-eval --trials 20), training seeds 0 and 1: 15 + 20 of 80 picked and placed and 10 + 18 squeezed, 9 + 6
    missed grasps, against 17 + 2, 11 + 1 and 12 + 19 linear (forceband_policy/README.md)."""

    image_height: int = 96
    image_width: int = 128
    encoder: str = "cnn"
    """cnn: a small convolutional network trained from scratch; dinov3: a pretrained DINOv3 ViT loaded from
    pretrained_dir (a local folder; never downloaded)."""
    cnn_channels: list = field(default_factory=lambda: [32, 64, 128])
    """Widths of the CNN stages: a stride-4 patchify stem, then one stride-2 stage per further entry."""
    pretrained_dir: str | None = None
    freeze_pretrained: bool = True

    d_model: int = 128
    heads: int = 4
    context_layers: int = 1
    """Transformer encoder layers over the conditioning tokens (image, entity tokens, state)."""
    decoder_layers: int = 3
    feedforward: int = 512
    dropout: float = 0.1

    velocity_t_min: float = 0.05
    """The decoder predicts the clean chunk; v = (x_t - chunk) / max(t, velocity_t_min), which bounds the
    velocity loss's weight on the clean-chunk error near t = 0 (model.py)."""
    flow_steps: int = 10
    """Euler steps from t = 1 (noise) to t = 0 (action) at inference."""
    t_distribution: str = "beta"
    """Training times: beta = t ~ Beta(t_beta_alpha, t_beta_beta) * 0.999 + 0.001 (openpi / LeRobot pi0),
    which for (1.5, 1) puts more samples near the noisy end, where the velocity decides which mode the
    chunk goes to; uniform = U(0.001, 1)."""
    t_beta_alpha: float = 1.5
    t_beta_beta: float = 1.0

    loss_weight_pose: float = 1.0
    loss_weight_grasp: float = 1.0
    loss_weight_force: float = 1.0
    """Per-component weights of the flow-matching loss (each component's mean squared velocity error over its
    columns and unmasked steps); the force weight is unused by the continuous and binary variants."""
    loss_weight_prior: float = 1.0
    """Weight of the chunk prior's own mean squared error to the chunk (same component weights), added to the
    flow-matching loss."""
    force_observation: bool | None = None
    """Feed the measured grip force (hand token column and state) to the network. None: the variant decides
    (force: yes; continuous and binary: no, as the paper's baselines). false with variant force is the
    "no force on the hand token" ablation."""
    binary_threshold: float = 0.5
    """binary variant: the network's g above this is open (1), else closed (0). Its targets are closed where the
    demonstrated hand grips a Table-2 object (processor.demonstrated_grip), and below this g for an object of
    unknown size."""

    augment: bool = True
    shift_px: int = 4
    """Image augmentation (training only): random shifts of up to this many pixels (replicated border)."""
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2

    turn_augmentation_deg: float = 180.0
    """Training only: each sample's scene is turned about the vertical through the tracked object by an angle
    drawn uniformly within +-this (processor.turn_about_object; the image is left as it is); 0 turns it off.
    Measured on the reduced Table-2 true-force set (30 demonstrations, table2_small_policy.yaml, 1500 steps,
    40 sim-eval layouts): 4 pick-and-places and 10 missed grasps with +-180 deg against 1 and 18 without. A plain
    MLP on the relation features, tested on 16 demonstrations of unseen placements: carry chunks 23 mm off the
    demonstration at 0.5 s with it, 36 mm without (forceband_policy/README.md)."""
    lead_in_motion_m: float = 0.01
    """Training samples start no earlier than one frame before the demonstrated hand has moved this far from
    where its episode starts (data.Frames.sample_starts); 0 keeps every frame. A person waits a moment before
    reaching, and the state cannot say how long it has waited: sampled from the lead-in, a policy at the start
    pose learns "wait, then go", re-plans from the same state and waits again (OpenVLA filters such no-op
    actions at episode starts for the same reason). Measured re-planning every 3 steps (40 layouts): 37 trials
    never gripped without it, 16 with it."""
    approach_perturbation_m: float = 0.03
    """Training only: during the approach, the observed hand is moved by up to 2x this (per axis, in the table
    plane) while the chunk keeps the demonstrated targets (processor.perturb_approach); 0 turns it off. Measured
    on the reduced Table-2 run (1500 steps, 20 layouts; at 0-2 successes of 20 the differences are within noise):
    on EMG2Force's labels 0.03 gave the run's only pick-and-places (2/20); on the true forces 0 gave 1/20 and
    0.03 0/20."""
    carry_perturbation_m: float = 0.03
    """Training only: while the object is lifted, the observed hand and object are moved together by up to 2x
    this per axis (never below the table) while the chunk keeps the demonstrated targets
    (processor.perturb_carry); 0 turns it off."""

    seed: int = 0
    steps: int = 6000
    batch_size: int = 32
    learning_rate: float = 1e-3
    """Measured on a retargeted 2-demonstration set (300 steps, batch 32): loss 0.257 at 1e-3 against 0.401 at
    3e-4 (which needs 500 steps to reach 0.256)."""
    weight_decay: float = 1e-4
    warmup_steps: int = 200
    grad_clip_norm: float = 1.0
    log_every: int = 50
    checkpoint_every: int = 500
    threads: int = 2
    """CPU threads: 2 on an idle 2-core machine (twice the samples/s of 1); on a machine busy with other jobs
    1 thread is faster (measured beside other work: 78 samples/s with 1, 48 with 2)."""
    device: str = "auto"
    """auto (CUDA when present, else CPU), cpu or cuda."""

    def __post_init__(self):
        problems = []

        def need(condition, message):
            if not condition:
                problems.append(message)

        need(self.variant in VARIANTS, f"variant={self.variant!r}: use one of {VARIANTS}")
        need(self.action_positions in POSITION_FRAMES,
             f"action_positions={self.action_positions!r}: use one of {POSITION_FRAMES}")
        need(self.planar_log_scale_m >= 0 and (self.planar_log_scale_m == 0 or self.action_positions != "absolute"),
             f"planar_log_scale_m={self.planar_log_scale_m}: must be >= 0; with action_positions=absolute set it "
             "to 0 (it gives resolution near the action frame's origin, which in the base frame is nowhere in "
             "particular)")
        need(self.chunk_size >= 1, f"chunk_size={self.chunk_size}: must be >= 1")
        need(1 <= self.n_action_steps <= max(1, self.chunk_size),
             f"n_action_steps={self.n_action_steps}: must be within 1..chunk_size ({self.chunk_size})")
        need(self.encoder in ENCODERS, f"encoder={self.encoder!r}: use one of {ENCODERS}")
        need(self.encoder != "dinov3" or bool(self.pretrained_dir),
             "encoder=dinov3 needs pretrained_dir: a local DINOv3 weights folder (config.json + weights)")
        need(len(self.cnn_channels) >= 1 and all(int(c) >= 1 for c in self.cnn_channels),
             f"cnn_channels={self.cnn_channels}: give at least one positive width")
        stride = self.image_stride
        need(self.image_height % stride == 0 and self.image_width % stride == 0,
             f"image {self.image_height}x{self.image_width} must be divisible by the encoder stride {stride} "
             f"(cnn: {CNN_STEM_STRIDE} * 2^(len(cnn_channels) - 1); dinov3: 16)")
        need(self.d_model >= 1 and self.heads >= 1 and self.d_model % self.heads == 0,
             f"d_model={self.d_model} must be a positive multiple of heads={self.heads}")
        need(self.context_layers >= 0 and self.decoder_layers >= 1,
             f"context_layers={self.context_layers} must be >= 0 and decoder_layers={self.decoder_layers} >= 1")
        need(self.feedforward >= 1, f"feedforward={self.feedforward}: must be >= 1")
        need(0.0 <= self.dropout < 1.0, f"dropout={self.dropout}: must be within [0, 1)")
        need(self.flow_steps >= 1, f"flow_steps={self.flow_steps}: must be >= 1")
        need(0.0 < self.velocity_t_min <= 1.0, f"velocity_t_min={self.velocity_t_min}: must be within (0, 1]")
        need(self.t_distribution in TIME_DISTRIBUTIONS,
             f"t_distribution={self.t_distribution!r}: use one of {TIME_DISTRIBUTIONS}")
        need(self.t_beta_alpha > 0 and self.t_beta_beta > 0, "t_beta_alpha and t_beta_beta must be > 0")
        weights = self.loss_weights
        need(all(w >= 0 for w in (self.loss_weight_pose, self.loss_weight_grasp, self.loss_weight_force,
                                   self.loss_weight_prior)),
             "loss weights must be >= 0")
        need(sum(weights.values()) > 0, f"variant {self.variant} has no component with a positive loss weight")
        need(0.0 < self.binary_threshold < 1.0, f"binary_threshold={self.binary_threshold}: must be within (0, 1)")
        need(self.shift_px >= 0, f"shift_px={self.shift_px}: must be >= 0")
        need(0 <= self.turn_augmentation_deg <= 180,
             f"turn_augmentation_deg={self.turn_augmentation_deg}: must be within [0, 180]")
        need(self.history_steps == 0 or (self.history_steps > 0 and self.n_action_steps >= 1
                                          and self.history_steps % self.n_action_steps == 0),
             f"history_steps={self.history_steps}: must be 0 or a multiple of n_action_steps={self.n_action_steps} "
             "(the earlier observation is an earlier re-plan's)")
        need(self.lead_in_motion_m >= 0, f"lead_in_motion_m={self.lead_in_motion_m}: must be >= 0")
        need(self.carry_perturbation_m >= 0, f"carry_perturbation_m={self.carry_perturbation_m}: must be >= 0")
        need(self.approach_perturbation_m >= 0, f"approach_perturbation_m={self.approach_perturbation_m}: must be >= 0")
        need(all(0 <= v < 1 for v in (self.brightness, self.contrast, self.saturation)),
             "brightness, contrast and saturation jitter must be within [0, 1)")
        need(self.steps >= 0 and self.batch_size >= 1, f"steps={self.steps} must be >= 0, batch_size >= 1")
        need(self.learning_rate > 0 and self.weight_decay >= 0, "learning_rate must be > 0, weight_decay >= 0")
        need(self.warmup_steps >= 0 and self.grad_clip_norm > 0, "warmup_steps >= 0 and grad_clip_norm > 0")
        need(self.log_every >= 1 and self.checkpoint_every >= 1, "log_every and checkpoint_every must be >= 1")
        need(self.threads >= 1, f"threads={self.threads}: must be >= 1")
        need(self.device in DEVICES, f"device={self.device!r}: use one of {DEVICES}")
        if problems:
            raise ConfigError("; ".join(problems))
        self.cnn_channels = [int(c) for c in self.cnn_channels]

    @property
    def image_stride(self) -> int:
        if self.encoder == "dinov3":
            return 16   # DINOv3's patch; the model checks the backbone's own
        return CNN_STEM_STRIDE * 2 ** (max(1, len(self.cnn_channels)) - 1)

    @property
    def uses_force_observation(self) -> bool:
        return self.variant == "force" if self.force_observation is None else bool(self.force_observation)

    @property
    def loss_weights(self) -> dict:
        """Weight per loss component for this variant (the baselines have no force target)."""
        weights = {"pose": self.loss_weight_pose, "grasp": self.loss_weight_grasp}
        if self.variant == "force":
            weights["force"] = self.loss_weight_force
        return weights

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict, source: str = "configuration") -> "PolicyConfig":
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: expected a mapping of settings, got {type(values).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"{source}: unknown settings {unknown}; known: {sorted(known)}")
        try:
            return cls(**values)
        except TypeError as error:
            raise ConfigError(f"{source}: {error}") from None

    @classmethod
    def from_yaml(cls, path, **overrides) -> "PolicyConfig":
        import yaml

        path = pathlib.Path(path)
        if not path.is_file():
            raise ConfigError(f"policy config {path} does not exist")
        try:
            document = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as error:
            raise ConfigError(f"{path} is not valid YAML: {error}") from None
        if not isinstance(document, dict):
            raise ConfigError(f"{path}: expected a mapping of settings at the top level")
        document.update({k: v for k, v in overrides.items() if v is not None})
        return cls.from_dict(document, str(path))

    def to_yaml(self, path):
        import yaml

        pathlib.Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    def replace(self, **changes) -> "PolicyConfig":
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def resume_settings(self) -> dict:
        """What a resumed run must keep (network shape, variant, data sampling, optimiser); the step budget,
        logging, threads and device may change."""
        changeable = {"steps", "log_every", "checkpoint_every", "threads", "device"}
        return {k: v for k, v in self.to_dict().items() if k not in changeable}
