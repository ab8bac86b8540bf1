"""The flow-matching action-chunk policy (paper section 4): the embodiment-agnostic image and the
spatial-relation tokens condition a transformer decoder whose K action queries carry the noisy chunk.

Flow-matching conventions (LeRobot's pi0 / openpi):
  t = 1 is Gaussian noise, t = 0 is the (normalised) action chunk; x_t = t * noise + (1 - t) * action, a
  straight path whose velocity dx_t/dt = noise - action is what the loss regresses (mean squared error,
  per-component weights for pose, grasp and force; steps past an episode's end or on invalid frames are
  masked out). Training draws t ~ Beta(1.5, 1) * 0.999 + 0.001 (more samples near the noisy end, where the
  velocity decides the chunk's mode; never exactly 0 or 1). Inference integrates forward Euler from t = 1 to
  t = 0 in `flow_steps` (10) steps of dt = -1 / flow_steps: x <- x + dt * v(x, t).

Parameterisation (x-prediction, velocity loss; Li & He 2025, "Back to Basics: Let Denoising Generative Models
Denoise"): the decoder outputs the clean chunk, and v = (x_t - chunk) / max(t, velocity_t_min). The clean chunk
is a chunk prior plus the decoder's correction (zero at initialisation). The prior is an MLP over the relation
features (PolicyProcessor.relation_features: every token row and the state at once, table-plane positions
relative to the hand), trained by its own mean squared error to the chunk (loss_weight_prior), so it learns the
chunk's conditional mean as fast as a plain regressor; the flow adds what a mean cannot hold (which of several
timings or paths) and detaches the prior, so it cannot pull the prior off the mean. Measured on the reduced
Table-2 truth set (30 demonstrations, 400 steps, one thread): the velocity-predicting decoder alone sampled
chunks ~100 mm off the demonstration at every step, that is, it had not yet learned to use its observation; with
the prior, 13 mm at the first step.

Conditioning tokens: the image encoder's feature map (one token per cell, learned 2-D position embedding), one
token per spatial-relation row (a shared MLP over the 23 columns; the leading one-hot columns make its first
layer add a learned embedding per entity kind, and the force column rides on the hand row only), one state
token, and one relation token (an MLP over the relation features: differences between rows, such as object
minus hand, are one linear layer there, while attention would have to learn them). A transformer encoder
mixes them; the decoder's queries are the noisy chunk's steps, each embedded with its step position, the flow
time (sinusoidal, as pi0: concatenated with the action embedding and mixed by an MLP), the prior's step and the
relation token, cross-attending to the conditioning tokens.
"""
import math

import torch
from torch import nn
from torch.nn import functional as F

from forceband_policy.configuration import ACTION_DIM, CNN_STEM_STRIDE, COMPONENT_COLUMNS, ConfigError, PolicyConfig
from forceband_policy.processor import relation_dim

TIME_MIN_PERIOD = 4e-3
TIME_MAX_PERIOD = 4.0


def sinusoidal_time_embedding(t, dim: int):
    """pi0's sine-cosine embedding of t in [0, 1] with periods from 4e-3 to 4 (B,) -> (B, dim)."""
    half = dim // 2
    fraction = torch.linspace(0.0, 1.0, half, device=t.device, dtype=t.dtype)
    period = TIME_MIN_PERIOD * (TIME_MAX_PERIOD / TIME_MIN_PERIOD) ** fraction
    angle = t[:, None] * (2 * math.pi / period)[None, :]
    embedding = torch.cat([torch.sin(angle), torch.cos(angle)], dim=-1)
    return F.pad(embedding, (0, dim - 2 * half))


class CnnEncoder(nn.Module):
    """A small from-scratch CNN: a stride-4 patchify stem, then stride-2 conv stages (GroupNorm, GELU).
    96x128 with the default widths -> a 6x8 map of d_model features (48 tokens)."""

    def __init__(self, channels, d_model: int):
        super().__init__()
        layers = [nn.Conv2d(3, channels[0], kernel_size=CNN_STEM_STRIDE, stride=CNN_STEM_STRIDE),
                  nn.GroupNorm(_groups(channels[0]), channels[0]), nn.GELU()]
        for previous, width in zip(channels[:-1], channels[1:]):
            layers += [nn.Conv2d(previous, width, kernel_size=3, stride=2, padding=1),
                       nn.GroupNorm(_groups(width), width), nn.GELU(),
                       nn.Conv2d(width, width, kernel_size=3, padding=1),
                       nn.GroupNorm(_groups(width), width), nn.GELU()]
        self.body = nn.Sequential(*layers)
        self.project = nn.Conv2d(channels[-1], d_model, kernel_size=1)

    def forward(self, image):  # (B, 3, H, W) -> (B, h * w, d)
        return self.project(self.body(image)).flatten(2).transpose(1, 2)


def _groups(width: int) -> int:
    return next(g for g in (8, 4, 2, 1) if width % g == 0)


class Dinov3Encoder(nn.Module):
    """A pretrained DINOv3 ViT (local weights, see forceband_emg2force.model.load_dinov3_backbone) whose
    patch tokens are projected to d_model; frozen by default."""

    def __init__(self, backbone, d_model: int, freeze: bool, patches: int):
        super().__init__()
        self.backbone = backbone
        self.patches = patches
        if freeze:
            for parameter in self.backbone.parameters():
                parameter.requires_grad_(False)
        self.project = nn.Linear(backbone.config.hidden_size, d_model)

    def forward(self, image):
        hidden = self.backbone(pixel_values=image).last_hidden_state
        return self.project(hidden[:, -self.patches:, :])


class FlowMatchingPolicy(nn.Module):
    def __init__(self, config: PolicyConfig, num_tokens: int, token_dim: int, dinov3_backbone_config: dict = None):
        super().__init__()
        self.config = config
        d = config.d_model
        if config.encoder == "dinov3":
            from forceband_emg2force.model import load_dinov3_backbone

            backbone = load_dinov3_backbone(config.pretrained_dir, dinov3_backbone_config)
            patch = int(backbone.config.patch_size)
            if config.image_height % patch or config.image_width % patch:
                raise ConfigError(f"the DINOv3 backbone's {patch}-pixel patches do not tile a "
                                  f"{config.image_height}x{config.image_width} image")
            cells = (config.image_height // patch) * (config.image_width // patch)
            self.image_encoder = Dinov3Encoder(backbone, d, config.freeze_pretrained, cells)
        else:
            stride = config.image_stride
            cells = (config.image_height // stride) * (config.image_width // stride)
            self.image_encoder = CnnEncoder(config.cnn_channels, d)
        self.image_position = nn.Parameter(torch.randn(1, cells, d) * 0.02)
        self.token_embedding = nn.Sequential(nn.Linear(token_dim, d), nn.GELU(), nn.Linear(d, d))
        self.state_embedding = nn.Sequential(nn.Linear(ACTION_DIM, d), nn.GELU(), nn.Linear(d, d))
        width = relation_dim(num_tokens, token_dim, config.history_steps > 0)
        self.relation_embedding = nn.Sequential(nn.Linear(width, 2 * d), nn.GELU(), nn.Linear(2 * d, d))
        self.chunk_prior = nn.Sequential(nn.Linear(width, 4 * d), nn.GELU(), nn.Linear(4 * d, 4 * d), nn.GELU(),
                                         nn.Linear(4 * d, config.chunk_size * ACTION_DIM))
        self.prior_embedding = nn.Linear(ACTION_DIM, d)
        self.modality = nn.Parameter(torch.randn(4, d) * 0.02)
        self.context = nn.TransformerEncoder(
            nn.TransformerEncoderLayer(d, config.heads, config.feedforward, config.dropout, activation="gelu",
                                       batch_first=True, norm_first=True),
            config.context_layers, norm=nn.LayerNorm(d), enable_nested_tensor=False) if config.context_layers else None
        self.action_embedding = nn.Linear(ACTION_DIM, d)
        self.action_time_mlp = nn.Sequential(nn.Linear(2 * d, d), nn.SiLU(), nn.Linear(d, d))
        self.step_position = nn.Parameter(torch.randn(1, config.chunk_size, d) * 0.02)
        self.decoder = nn.TransformerDecoder(
            nn.TransformerDecoderLayer(d, config.heads, config.feedforward, config.dropout, activation="gelu",
                                       batch_first=True, norm_first=True),
            config.decoder_layers, norm=nn.LayerNorm(d))
        self.correction_head = nn.Linear(d, ACTION_DIM)
        nn.init.zeros_(self.correction_head.weight)
        nn.init.zeros_(self.correction_head.bias)
        weights = torch.zeros(len(COMPONENT_COLUMNS), ACTION_DIM)
        component_weights = torch.zeros(len(COMPONENT_COLUMNS))
        for row, (name, columns) in enumerate(COMPONENT_COLUMNS.items()):
            weights[row, list(columns)] = 1.0 / len(columns)
            component_weights[row] = config.loss_weights.get(name, 0.0)
        self.register_buffer("component_columns", weights, persistent=False)
        self.register_buffer("component_weights", component_weights, persistent=False)

    def dinov3_backbone_config(self):
        if self.config.encoder != "dinov3":
            return None
        return self.image_encoder.backbone.config.to_dict()

    def encode(self, observation: dict):
        """Preprocessed observation (PolicyProcessor.preprocess) -> (conditioning tokens (B, N, d), the chunk
        prior (B, K, 11), normalised, and what every decoder query adds for it (B, K, d): the prior's step and
        the relation token, computed once for all flow steps)."""
        image = self.image_encoder(observation["image"]) + self.image_position + self.modality[0]
        tokens = self.token_embedding(observation["tokens"]) + self.modality[1]
        state = self.state_embedding(observation["state"])[:, None, :] + self.modality[2]
        relation = self.relation_embedding(observation["relation"])[:, None, :] + self.modality[3]
        context = torch.cat([image, tokens, state, relation], dim=1)
        if self.context is not None:
            context = self.context(context)
        prior = self.chunk_prior(observation["relation"]).view(-1, self.config.chunk_size, ACTION_DIM)
        query_condition = self.prior_embedding(prior.detach()) + context[:, -1:, :]
        return context, prior, query_condition

    def velocity(self, conditioning, x_t, t):
        """v(x_t, t | conditioning): (B, K, 11) noisy chunk, (B,) times -> (B, K, 11). The decoder predicts the
        clean chunk as prior + correction; the velocity follows from it (see the module docstring)."""
        context, prior, query_condition = conditioning
        steps = x_t.shape[1]
        time = sinusoidal_time_embedding(t, self.config.d_model)[:, None, :].expand(-1, steps, -1)
        queries = self.action_time_mlp(torch.cat([self.action_embedding(x_t), time], dim=-1))
        queries = queries + self.step_position[:, :steps] + query_condition[:, :steps]
        chunk = prior.detach()[:, :steps] + self.correction_head(self.decoder(queries, context))
        return (x_t - chunk) / t.clamp_min(self.config.velocity_t_min)[:, None, None]

    def sample_time(self, batch: int, device):
        config = self.config
        if config.t_distribution == "uniform":
            u = torch.rand(batch, device=device)
        else:
            u = torch.distributions.Beta(torch.tensor(config.t_beta_alpha, device=device),
                                         torch.tensor(config.t_beta_beta, device=device)).sample((batch,))
        return u * 0.999 + 0.001

    def forward(self, observation: dict, action, mask):
        """Training loss. action (B, K, 11) normalised targets; mask (B, K) true where the step counts.
        Returns (loss, {component: loss}) with each component the mean squared velocity error over its
        columns and the unmasked steps, the loss their weighted mean."""
        noise = torch.randn_like(action)
        t = self.sample_time(action.shape[0], action.device)
        x_t = t[:, None, None] * noise + (1 - t[:, None, None]) * action
        conditioning = self.encode(observation)
        weight = mask.to(action.dtype)[..., None]

        def weighted(error):
            per_column = (error * weight).sum(dim=(0, 1)) / weight.sum().clamp_min(1.0)
            components = self.component_columns @ per_column
            return components, (components * self.component_weights).sum() / self.component_weights.sum()

        components, loss = weighted((self.velocity(conditioning, x_t, t) - (noise - action)) ** 2)
        _, prior_loss = weighted((conditioning[1] - action) ** 2)
        loss = loss + self.config.loss_weight_prior * prior_loss
        names = list(COMPONENT_COLUMNS)
        return loss, {names[i]: components[i].detach() for i in range(len(names)) if self.component_weights[i] > 0}

    @torch.no_grad()
    def sample(self, observation: dict, noise):
        """Euler from t = 1 (noise (B, K, 11)) to t = 0 in flow_steps steps -> normalised chunk (B, K, 11)."""
        conditioning = self.encode(observation)
        steps = self.config.flow_steps
        dt = -1.0 / steps
        x = noise
        for i in range(steps):
            t = torch.full((x.shape[0],), 1.0 + i * dt, device=x.device, dtype=x.dtype)
            x = x + dt * self.velocity(conditioning, x, t)
        return x
