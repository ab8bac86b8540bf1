# Default policy training configuration (`forceband policy train --config` takes a file of this shape; any
# subset of the keys). Values equal the PolicyConfig defaults in forceband_policy/configuration.py.
variant: force             # force | continuous | binary (the --variant flag overrides it)
chunk_size: 50             # K action steps per chunk (5 s at 10 fps)
n_action_steps: 10         # executed before re-planning (1 s at 10 fps)
history_steps: 10          # the state this many frames earlier is an input too (0 = none)
action_positions: object   # chunk positions as offsets from the tracked object at its start (or relative, absolute)
planar_log_scale_m: 0.02   # the flow sees table-plane positions as sign(x) ln(1 + |x| / 0.02 m): mm at the grasp (0 = linear)
image_height: 96
image_width: 128
encoder: cnn               # cnn (from scratch) or dinov3 (needs pretrained_dir)
cnn_channels: [32, 64, 128]   # stride-4 stem, then stride-2 stages: 96x128 -> 6x8 tokens
pretrained_dir: null       # local DINOv3 ViT folder (config.json + weights); never downloaded
freeze_pretrained: true
d_model: 128
heads: 4
context_layers: 1          # encoder layers over image + entity + state tokens
decoder_layers: 3
feedforward: 512
dropout: 0.1
velocity_t_min: 0.05       # the decoder predicts the clean chunk; v = (x_t - chunk) / max(t, this)
flow_steps: 10             # Euler steps t = 1 (noise) -> 0 (action) at inference
t_distribution: beta       # t ~ Beta(alpha, beta) * 0.999 + 0.001 in training (or uniform)
t_beta_alpha: 1.5
t_beta_beta: 1.0
loss_weight_pose: 1.0      # p and r6D
loss_weight_grasp: 1.0     # g
loss_weight_force: 1.0     # f (force variant only)
loss_weight_prior: 1.0     # the chunk prior's own regression loss
force_observation: null    # null: the variant decides (force: yes, baselines: no); false = no-force ablation
binary_threshold: 0.5      # binary variant: g above this is open (targets: closed where the hand grips)
turn_augmentation_deg: 180.0    # each sample's scene turned about the object by up to this (training only)
lead_in_motion_m: 0.01     # samples start once the demonstrated hand starts moving (training only; 0 = every frame)
approach_perturbation_m: 0.03  # the observed hand moved around the approach path (training only)
carry_perturbation_m: 0.03     # ... and hand with object around the carry (training only)
augment: true              # image shifts and colour jitter in training
shift_px: 4
brightness: 0.2
contrast: 0.2
saturation: 0.2
seed: 0
steps: 6000
batch_size: 32
learning_rate: 0.001      # 2x faster to the same loss than 3e-4 (measured, configuration.py)
weight_decay: 0.0001
warmup_steps: 200
grad_clip_norm: 1.0
log_every: 50
checkpoint_every: 500
threads: 2
device: auto               # auto (CUDA when present), cpu or cuda
