# A smaller policy for the reduced Table-2 run on a shared 2-core CPU (`forceband experiment table2
# --policy-config forceband_ur5/config/table2_small_policy.yaml`): half the widths of
# forceband_policy/config/train_default.yaml, a fourth CNN stage (12 image tokens instead of 48: 25 % more
# samples/s at the same loss, measured), no dropout, a higher learning rate and a shorter warm-up, so 1500 steps
# train it (the same 400 steps reached flow loss 0.17 at 3e-3 without dropout against 0.29 at 1e-3 with 0.1).
# The full run uses the default config.
cnn_channels: [16, 32, 64, 64]
d_model: 64
heads: 4
context_layers: 1
decoder_layers: 2
feedforward: 256
dropout: 0.0
learning_rate: 0.003
warmup_steps: 50
checkpoint_every: 100
