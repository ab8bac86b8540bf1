"""The flow-matching model, processor and sampler on small in-memory episodes."""
import numpy as np
import pytest
import torch

from forceband_retarget.tokens import TOKEN_LAYOUT

from forceband_policy.checkpoint import Policy
from forceband_policy.configuration import FORCE, GRASP, ConfigError, PolicyConfig
from forceband_policy.data import ChunkSampler, Frames


def _frames(toy, episodes=1, length=8, seed=1, invalid=()):
    rng = np.random.default_rng(seed)
    return Frames.from_episodes([toy.make_episode(rng, length, invalid).columns() for _ in range(episodes)],
                                ["ketchup"] * episodes)


def _policy(config, frames):
    torch.manual_seed(config.seed)
    policy = Policy(config, frames.tokens.shape[1], TOKEN_LAYOUT["token_dim"])
    policy.processor.fit(frames, config.chunk_size)
    return policy


def _chunk(policy, frames, index, seed=0):
    noise = torch.randn((1, policy.config.chunk_size, 11), generator=torch.Generator().manual_seed(seed))
    policy.eval()
    past = frames.past_index(np.array([index]), policy.config.history_steps)
    chunk = policy.predict(torch.from_numpy(frames.images[index:index + 1]),
                           torch.from_numpy(frames.tokens[index:index + 1]),
                           torch.from_numpy(frames.state[index:index + 1]), torch.from_numpy(frames.state[past]),
                           noise)
    policy.train()
    return chunk[0].numpy()


def test_loss_decreases_and_the_sampler_reproduces_a_memorised_chunk(toy):
    frames = _frames(toy)
    config = toy.tiny_config(augment=False, batch_size=8, carry_perturbation_m=0.0)
    policy = _policy(config, frames)
    truth, _ = frames.chunk(np.array([0]), config.chunk_size)
    before = np.abs(_chunk(policy, frames, 0) - truth[0])
    optimizer = torch.optim.AdamW(policy.parameters(), lr=3e-3, weight_decay=0.0)
    sampler = ChunkSampler(frames, config)
    losses = []
    for step in range(600):
        torch.manual_seed(step)
        loss, terms = policy(sampler.batch(step, config.batch_size))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert set(terms) == {"pose", "grasp", "force"}
    assert np.mean(losses[-50:]) < 0.25 * np.mean(losses[:50])
    after = np.abs(_chunk(policy, frames, 0) - truth[0])
    assert after[:, :3].max() < 0.3 * before[:, :3].max()      # positions (m)
    assert after[:, :3].max() < 0.05
    assert after[:, GRASP].max() < 0.25 and after[:, FORCE].max() < 1.5   # g in [0, 1], f (N) in 0..6


def test_steps_past_the_episode_end_and_invalid_frames_are_masked_out_of_the_loss(toy):
    frames = _frames(toy, episodes=2, length=6, invalid=(4,))
    action, mask = frames.chunk(np.array([3, 8]), 5)
    # start 3 of episode 0 (frames 0..5): steps 3, 4 (invalid), 5, then the end; start 8 = frame 2 of episode 1
    # (frames 6..11, its frame 4 = index 10 invalid)
    np.testing.assert_array_equal(mask, [[True, False, True, False, False], [True, True, False, True, False]])
    np.testing.assert_array_equal(action[0, 3], frames.action[5])       # padded with the last action

    config = toy.tiny_config(chunk_size=5, augment=False)
    policy = _policy(config, frames).eval()
    batch = ChunkSampler(frames, config).batch(0, 4)
    outputs = []

    def keep(module, args, out):
        out.retain_grad()
        outputs.append(out)

    policy.network.correction_head.register_forward_hook(keep)
    policy.network.chunk_prior.register_forward_hook(keep)
    loss, _ = policy(batch)
    loss.backward()
    correction = outputs[1].grad.abs().sum(dim=-1)        # (B, K): how much each step's velocity counts
    prior = outputs[0].grad.view(correction.shape + (-1,)).abs().sum(dim=-1)    # and each step of the prior
    for gradient in (correction, prior):
        assert (gradient[~batch["mask"]] == 0).all()
        assert (gradient[batch["mask"]] > 0).all()


def test_sampling_starts_only_on_valid_frames(toy):
    frames = _frames(toy, episodes=1, length=10, invalid=(0, 1, 2))
    sampler = ChunkSampler(frames, toy.tiny_config())
    starts = np.concatenate([sampler.batch(step, 16)["state"].numpy() for step in range(5)])
    assert not np.isin(starts[:, 0], frames.state[:3, 0]).any()


def test_samples_skip_the_idle_lead_in_and_see_the_state_history_steps_earlier_in_their_own_episode(toy):
    rng = np.random.default_rng(3)
    frames = Frames.from_episodes([toy.make_episode(rng, 12, invalid).columns() for invalid in ((), (6,))])
    frames.action[:3, :3] = frames.state[:3, :3] = frames.state[0, :3]    # the hand waits 3 frames, then reaches
    starts = frames.sample_starts(0.01)
    assert starts[0] == 2, "from the frame whose chunk starts moving"
    np.testing.assert_array_equal(starts[starts >= 12], frames.starts[frames.starts >= 12])
    np.testing.assert_array_equal(frames.sample_starts(0.0), frames.starts)
    #            4 back   invalid 4 back -> newest valid   before the episode   the previous episode is not seen
    index = np.array([21, 22, 14, 13, 5])
    np.testing.assert_array_equal(frames.past_index(index, 4), [17, 17, 12, 12, 1])
    np.testing.assert_array_equal(frames.past_index(index, 0), index)
    batch = ChunkSampler(frames, toy.tiny_config(turn_augmentation_deg=0.0, approach_perturbation_m=0.0,
                                                  carry_perturbation_m=0.0)).batch(0, 32)
    for state, past_state in zip(batch["state"].numpy(), batch["past_state"].numpy()):
        same = np.flatnonzero((frames.state == state).all(axis=1))          # the idle frames share a state
        assert (frames.state[frames.past_index(same, 4)] == past_state).all(axis=1).any()


def test_normalisation_lives_in_the_state_dict_and_leaves_r6d_alone(toy):
    frames = _frames(toy, episodes=3)
    policy = _policy(toy.tiny_config(turn_augmentation_deg=0.0, carry_perturbation_m=0.0), frames)
    keys = policy.state_dict().keys()
    assert {"processor.action.centre", "processor.action.half_range", "processor.tokens.centre",
            "processor.state.centre"} <= set(keys)
    chunks, mask = frames.chunk(frames.starts, policy.config.chunk_size)
    actions = torch.from_numpy(chunks)
    tokens, state = torch.from_numpy(frames.tokens[frames.starts]), torch.from_numpy(frames.state[frames.starts])
    targets = policy.processor.action_targets(actions, tokens, state)
    np.testing.assert_allclose(targets[..., 3:9], actions[..., 3:9])                 # r6D passes through
    positions = targets[..., :3][torch.from_numpy(mask)]
    assert positions.abs().max() <= 1.0 + 1e-5 and positions.abs().max() > 0.99   # positions in [-1, 1]
    np.testing.assert_allclose(policy.processor.postprocess(targets, tokens, state), actions, atol=1e-5)


def test_turned_training_samples_stay_within_the_fitted_ranges(toy):
    frames = _frames(toy, episodes=3)
    policy = _policy(toy.tiny_config(), frames)
    processor = policy.processor
    turned, plain = ChunkSampler(frames, policy.config), ChunkSampler(frames, toy.tiny_config(turn_augmentation_deg=0.0))
    for step in range(10):
        batch, unturned = turned.batch(step, 16), plain.batch(step, 16)
        assert not torch.allclose(batch["action"], unturned["action"])
        torch.testing.assert_close(batch["action"][..., 9:], unturned["action"][..., 9:])    # g and f unturned
        targets = processor.action_targets(batch["action"], batch["tokens"], batch["state"])[batch["mask"]]
        assert targets[:, :3].abs().max() <= 1.2        # FIT_TURNS: within 8 %, plus the perturbations' tails
        observation = processor.preprocess(batch["image"], batch["tokens"], batch["state"], batch["past_state"])
        assert observation["relation"].abs().max() <= 1.2


def test_relative_positions_are_offsets_from_the_chunk_start(toy):
    frames = _frames(toy, episodes=3)
    chunks, _ = frames.chunk(frames.starts, 4)
    actions = torch.from_numpy(chunks)
    tokens, state = torch.from_numpy(frames.tokens[frames.starts]), torch.from_numpy(frames.state[frames.starts])
    relative = _policy(toy.tiny_config(action_positions="relative"), frames).processor
    absolute = _policy(toy.tiny_config(action_positions="absolute", planar_log_scale_m=0.0), frames).processor
    moved = state.clone()
    moved[:, :3] += torch.tensor([0.1, -0.05, 0.02])
    shifted = actions.clone()
    shifted[..., :3] += torch.tensor([0.1, -0.05, 0.02])
    # the same motion from a shifted start is the same target for the relative policy, not for the absolute one
    torch.testing.assert_close(relative.action_targets(shifted, tokens, moved),
                               relative.action_targets(actions, tokens, state))
    assert not torch.allclose(absolute.action_targets(shifted, tokens, moved),
                              absolute.action_targets(actions, tokens, state))
    # and the relative policy's output lands where its observed start says
    torch.testing.assert_close(relative.postprocess(relative.action_targets(actions, tokens, state), tokens,
                                                    moved)[..., :3], shifted[..., :3], atol=1e-5, rtol=0)


def test_object_positions_are_offsets_from_the_tracked_object_turned_into_the_base_frame(toy):
    """The same object placement and the same chunk are the same target wherever the TCP starts, and an
    object moved on the table (scene frame) moves the chunk by that offset turned by T_base_scene."""
    from scipy.spatial.transform import Rotation

    from forceband_policy.processor import OBJECT_ROW, TOKEN_POSITION

    frames = _frames(toy, episodes=3)
    frames.rotation_base_scene = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    processor = _policy(toy.tiny_config(action_positions="object"), frames).processor
    chunks, _ = frames.chunk(frames.starts, 4)
    actions = torch.from_numpy(chunks)
    tokens, state = torch.from_numpy(frames.tokens[frames.starts]), torch.from_numpy(frames.state[frames.starts])
    targets = processor.action_targets(actions, tokens, state)
    hand_moved_tokens, hand_moved_state = tokens.clone(), state.clone()
    hand_moved_tokens[:, 0, TOKEN_POSITION] += torch.tensor([0.1, 0.0, 0.0])      # scene x ...
    hand_moved_state[:, :3] += torch.tensor([0.0, 0.1, 0.0])                      # ... is base y at 90 deg
    torch.testing.assert_close(processor.action_targets(actions, hand_moved_tokens, hand_moved_state), targets)
    object_moved = tokens.clone()
    object_moved[:, OBJECT_ROW, TOKEN_POSITION] += torch.tensor([0.02, -0.03, 0.0])
    out = processor.postprocess(targets, object_moved, state)[..., :3]
    torch.testing.assert_close(out, actions[..., :3] + torch.tensor([0.03, 0.02, 0.0], dtype=out.dtype),
                               atol=1e-5, rtol=0)


def test_planar_positions_through_the_symmetric_log_resolve_millimetres_at_the_grasp_and_come_back(toy):
    frames = _frames(toy, episodes=3)
    chunks, _ = frames.chunk(frames.starts, 4)
    actions = torch.from_numpy(chunks)
    tokens, state = torch.from_numpy(frames.tokens[frames.starts]), torch.from_numpy(frames.state[frames.starts])
    linear = _policy(toy.tiny_config(action_positions="object", planar_log_scale_m=0.0), frames).processor
    logged = _policy(toy.tiny_config(action_positions="object"), frames).processor
    for processor in (linear, logged):   # the chunk comes back from the flow's space
        out = processor.postprocess(processor.action_targets(actions, tokens, state), tokens, state)
        torch.testing.assert_close(out[..., :3], actions[..., :3].to(out.dtype), atol=1e-5, rtol=0)
    # 5 mm beside the tracked object, against 5 mm beside a point 30 cm from it
    origin = linear.action_origin(tokens[:1], state[:1])[0]
    near, far = torch.zeros((1, 4, 11)), torch.zeros((1, 4, 11))
    near[0, :, :3] = origin + torch.tensor([[0.0, 0.0, 0.06], [0.005, 0.0, 0.06], [0.0, 0.0, 0.06], [0.0, 0.0, 0.06]])
    far[0, :, :3] = origin + torch.tensor([[0.3, 0.0, 0.06], [0.305, 0.0, 0.06], [0.3, 0.0, 0.06], [0.3, 0.0, 0.06]])

    def step(processor, chunk):
        target = processor.action_targets(chunk, tokens[:1], state[:1])[0]
        return float(target[1, 0] - target[0, 0])

    assert step(logged, near) > 3 * step(linear, near)
    assert step(logged, far) < step(logged, near) / 5
    wild = torch.full((1, 4, 11), 1e6)
    assert torch.isfinite(logged.postprocess(wild, tokens[:1], state[:1])).all()
    with pytest.raises(ConfigError, match="planar_log_scale_m=0.02: .*with action_positions=absolute set it to 0"):
        PolicyConfig(action_positions="absolute")


def test_the_baselines_change_only_what_the_action_head_is_trained_on(toy):
    frames = _frames(toy, episodes=3)
    actions = torch.from_numpy(frames.action)[:, None]
    all_tokens, all_state = torch.from_numpy(frames.tokens), torch.from_numpy(frames.state)
    binary = _policy(toy.tiny_config(variant="binary"), frames)
    targets = binary.processor.action_targets(actions, all_tokens, all_state)
    assert set(targets[..., GRASP].unique().tolist()) == {-1.0, 1.0}
    assert (targets[..., FORCE] == 0).all()
    out = binary.processor.postprocess(targets, all_tokens, all_state)
    assert set(out[..., GRASP].unique().tolist()) == {0.0, 1.0} and (out[..., FORCE] == 0).all()
    continuous = _policy(toy.tiny_config(variant="continuous"), frames)
    out = continuous.processor.postprocess(continuous.processor.action_targets(actions, all_tokens, all_state),
                                           all_tokens, all_state)
    np.testing.assert_allclose(out[..., GRASP], actions[..., GRASP], atol=1e-5)
    assert (out[..., FORCE] == 0).all()
    # the baselines do not see the measured force; the force policy does
    pressing = np.flatnonzero(frames.state[:, FORCE] > 1.0)[:2]
    image, tokens, state = (torch.from_numpy(a[pressing]) for a in (frames.images, frames.tokens, frames.state))
    seen = continuous.processor.preprocess(image, tokens, state, state)
    assert (seen["tokens"][:, 0, -1] == 0).all() and (seen["state"][:, FORCE] == 0).all()
    assert (seen["relation"][:, -1] == 0).all(), "nor the force of the earlier state"
    force = _policy(toy.tiny_config(variant="force"), frames).processor.preprocess(image, tokens, state, state)
    assert (force["tokens"][:, 0, -1] != 0).all() and (force["state"][:, FORCE] != 0).all()


def test_binary_targets_close_where_the_demonstrated_hand_grips_its_object(toy):
    """A person's aperture on the ketchup is its width (46 mm, g = 0.54 > the 0.5 threshold): closed by the
    contact gate on the tokens, never by the threshold."""
    from forceband_driver.objects import OBJECTS
    from forceband_retarget.tokens import TOKEN_LAYOUT as LAYOUT

    episode = toy.make_episode(np.random.default_rng(3), 20)
    held = episode.state[:, FORCE] > 0
    width_g = OBJECTS["ketchup"].contact_width_mm / 85.0
    scalar = LAYOUT["columns"]["scalar"][0]
    episode.tokens[held, 0, scalar] = width_g
    episode.state[held, GRASP] = width_g
    episode.action[:, GRASP] = np.r_[episode.state[1:, GRASP], episode.state[-1, GRASP]]
    columns = episode.columns()
    frames = Frames.from_episodes([columns], ["ketchup"]).with_binary_grasp(0.5)
    closes_at = int(np.argmax(held))
    assert held.sum() >= 5 and 0 < closes_at
    assert (frames.action[closes_at - 1:, GRASP] == 0.0).all(), "closed from the action that reaches the grasp"
    assert (frames.action[:closes_at - 1, GRASP] == 1.0).all(), "open on the way"
    unknown = Frames.from_episodes([columns], ["a_lab_mug"]).with_binary_grasp(0.5)
    assert (unknown.action[:, GRASP] == 1.0).all(), "an object of unknown size falls back on the threshold"
    assert (Frames.from_episodes([columns], ["ketchup"]).action[:, GRASP] == columns["action"][:, GRASP]).all()


def test_config_refuses_bad_values_with_reasons(toy, tmp_path):
    with pytest.raises(ConfigError, match="variant='gripper'"):
        PolicyConfig(variant="gripper")
    with pytest.raises(ConfigError, match="n_action_steps=60"):
        PolicyConfig(n_action_steps=60)
    with pytest.raises(ConfigError, match="history_steps=5: must be 0 or a multiple of n_action_steps=10"):
        PolicyConfig(history_steps=5)
    with pytest.raises(ConfigError, match="pretrained_dir"):
        PolicyConfig(encoder="dinov3")
    (tmp_path / "bad.yaml").write_text("chunk_size: 50\nlearning_rat: 0.1\n")
    with pytest.raises(ConfigError, match="unknown settings \\['learning_rat'\\]"):
        PolicyConfig.from_yaml(tmp_path / "bad.yaml")


def test_default_yaml_equals_the_dataclass_and_round_trips(toy, tmp_path):
    from importlib import resources

    default = resources.files("forceband_policy").parent / "config" / "train_default.yaml"
    assert PolicyConfig.from_yaml(default) == PolicyConfig()
    config = toy.tiny_config(variant="binary")
    config.to_yaml(tmp_path / "c.yaml")
    assert PolicyConfig.from_yaml(tmp_path / "c.yaml") == config


def test_a_local_dinov3_directory_serves_as_the_image_encoder(toy, tmp_path):
    """A small DINOv3 ViT saved with transformers' save_pretrained stands in for real weights (never downloaded)."""
    from transformers import DINOv3ViTConfig, DINOv3ViTModel

    from forceband_policy import checkpoint
    from forceband_policy.checkpoint import PolicyCheckpoint

    weights = tmp_path / "dinov3-tiny"
    DINOv3ViTModel(DINOv3ViTConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                                   patch_size=16, num_register_tokens=2)).save_pretrained(weights)
    frames = _frames(toy, episodes=2)
    config = toy.tiny_config(encoder="dinov3", pretrained_dir=str(weights))
    policy = _policy(config, frames)
    assert not any(p.requires_grad for p in policy.network.image_encoder.backbone.parameters())
    loss, _ = policy(ChunkSampler(frames, config).batch(0, 4))
    loss.backward()
    chunk = _chunk(policy, frames, 0)
    checkpoint.save(tmp_path / "dino.pt", PolicyCheckpoint(policy, 10, TOKEN_LAYOUT, 3, ["ketchup"]))
    (weights / "config.json").unlink()          # the checkpoint needs the weights folder no more
    loaded = checkpoint.load(tmp_path / "dino.pt").policy
    np.testing.assert_allclose(_chunk(loaded, frames, 0), chunk, atol=1e-5)
    with pytest.raises(FileNotFoundError, match="never downloads"):
        Policy(toy.tiny_config(encoder="dinov3", pretrained_dir=str(tmp_path / "absent")), 3, 23)
