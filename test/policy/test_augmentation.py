"""The approach and carry perturbations, the turn and the translation-invariant relation features, checked
against the one token builder (forceband_retarget.tokens.build_tokens) on real poses."""
import numpy as np
import torch
from scipy.spatial.transform import Rotation

from forceband_retarget.rotations import make_pose, to_r6d
from forceband_retarget.tokens import build_tokens

from forceband_policy.processor import (HISTORY_COLUMNS, PolicyProcessor, perturb_approach, perturb_carry,
                                        turn_about_object)

TOP_DOWN = np.diag([1.0, -1.0, -1.0])


def _scene(hand_xyz, object_xyz, object_yaw=0.4, target_xy=(0.3, 0.2), grasp=0.6, force=0.0):
    hand = make_pose(TOP_DOWN, hand_xyz)
    entities = [("object", make_pose(Rotation.from_euler("z", object_yaw).as_matrix(), object_xyz)),
                ("target", make_pose(Rotation.from_euler("z", -0.3).as_matrix(), [*target_xy, 0.0]))]
    return build_tokens(hand, grasp, force, entities)


def test_the_perturbed_hand_is_the_token_builders_hand_moved_and_the_state_follows_in_the_base_frame():
    rotation_base_scene = Rotation.from_euler("z", 0.7).as_matrix()
    approach = _scene([0.45, 0.0, 0.2], [0.5, -0.1, 0.0])
    at_object = _scene([0.5, -0.1, 0.06], [0.5, -0.1, 0.0])          # hand on the object: not the approach
    lifted = _scene([0.5, -0.1, 0.15], [0.5, -0.1, 0.09])             # object in the air: not the approach
    tokens = np.stack([approach, at_object, lifted])
    hand_scene = tokens[:, 0, 3:6].astype(float)
    state = np.zeros((3, 11), np.float32)
    state[:, :3] = hand_scene @ rotation_base_scene.T + [0.1, 0.2, 0.0]
    state[:, 3:9] = to_r6d(rotation_base_scene @ TOP_DOWN)
    past_state = state.copy()
    past_state[:, 2] += 0.05
    perturbed, moved_state, moved_past = perturb_approach(tokens, state, past_state, rotation_base_scene, 0.03,
                                                          np.random.default_rng(0))

    offset = perturbed[0, 0, 3:6] - tokens[0, 0, 3:6]
    assert 0.001 < np.linalg.norm(offset) <= 2 * 0.03 * np.sqrt(2) + 1e-6 and offset[2] == 0.0
    expected = _scene(hand_scene[0] + offset, [0.5, -0.1, 0.0])
    np.testing.assert_allclose(perturbed[0], expected, atol=1e-5)   # every row as if the hand were there
    np.testing.assert_allclose(moved_state[0, :3], state[0, :3] + rotation_base_scene @ offset, atol=1e-5)
    np.testing.assert_array_equal(moved_state[0, 3:], state[0, 3:])
    np.testing.assert_allclose(moved_past - past_state, moved_state - state, atol=1e-6)   # the motion since stays
    np.testing.assert_array_equal(perturbed[1:], tokens[1:])
    np.testing.assert_array_equal(moved_state[1:], state[1:])
    assert np.array_equal(tokens[0], approach), "the input is not modified"


def test_the_carry_perturbation_moves_hand_and_held_object_together_and_never_below_the_table():
    rotation_base_scene = Rotation.from_euler("z", 0.7).as_matrix()
    carried = _scene([0.5, -0.1, 0.15], [0.5, -0.1, 0.09], force=6.0)
    just_lifted = _scene([0.5, -0.1, 0.075], [0.5, -0.1, 0.015], force=6.0)
    on_table = _scene([0.45, 0.0, 0.2], [0.5, -0.1, 0.0])
    tokens = np.stack([carried, just_lifted, on_table])
    state = np.zeros((3, 11), np.float32)
    state[:, :3] = tokens[:, 0, 3:6].astype(float) @ rotation_base_scene.T
    past_state = state.copy()
    for seed in range(20):
        moved, moved_state, moved_past = perturb_carry(tokens, state, past_state, rotation_base_scene, 0.03,
                                                       np.random.default_rng(seed))
        offset = moved[0, 0, 3:6] - tokens[0, 0, 3:6]
        assert np.abs(offset).max() <= 0.06 + 1e-6
        expected = _scene(np.array([0.5, -0.1, 0.15]) + offset, np.array([0.5, -0.1, 0.09]) + offset, force=6.0)
        np.testing.assert_allclose(moved[0], expected, atol=1e-5)   # the target row sees the hand moved
        np.testing.assert_allclose(moved_state[0, :3] - state[0, :3], rotation_base_scene @ offset, atol=1e-5)
        np.testing.assert_allclose(moved_past - past_state, moved_state - state, atol=1e-6)
        assert moved[1, 1, 5] >= 0.01 - 1e-6, "the held object stays above the table"
        np.testing.assert_array_equal(moved[2], on_table)            # the approach is not the carry


def test_relation_features_are_the_same_anywhere_on_the_table_but_not_at_another_height():
    here = _scene([0.45, 0.0, 0.2], [0.5, -0.1, 0.0], target_xy=(0.3, 0.2))
    shift = np.array([0.07, -0.12, 0.0])
    there = _scene(np.array([0.45, 0.0, 0.2]) + shift, np.array([0.5, -0.1, 0.0]) + shift,
                   target_xy=(0.3 + shift[0], 0.2 + shift[1]))
    higher = _scene([0.45, 0.0, 0.25], [0.5, -0.1, 0.0])
    state = torch.zeros(1, 11)

    def features(tokens, state_xy):
        moved = state.clone()
        moved[0, :2] = torch.tensor(state_xy)
        return PolicyProcessor.relation_features(torch.from_numpy(tokens)[None], moved)

    torch.testing.assert_close(features(here, (0.45, 0.0)), features(there, (0.52, -0.12)), atol=1e-6, rtol=0)
    assert not torch.allclose(features(here, (0.45, 0.0)), features(higher, (0.45, 0.0)))


def test_relation_features_with_an_earlier_state_see_the_motion_since_it_and_its_grip_but_not_where_it_was():
    tokens = torch.from_numpy(_scene([0.45, 0.0, 0.2], [0.5, -0.1, 0.0]))[None]
    state = torch.zeros(1, 11)
    state[0, :3] = torch.tensor([0.45, 0.0, 0.2])
    at_rest = PolicyProcessor.relation_features(tokens, state, state)
    past = state.clone()
    past[0, :3] -= torch.tensor([0.02, -0.01, 0.03])
    past[0, 9:] = torch.tensor([0.3, 4.0])
    moving = PolicyProcessor.relation_features(tokens, state, past)
    plain = PolicyProcessor.relation_features(tokens, state)
    assert at_rest.shape[1] == moving.shape[1] == plain.shape[1] + HISTORY_COLUMNS
    torch.testing.assert_close(at_rest[:, :plain.shape[1]], plain)
    torch.testing.assert_close(moving[0, -HISTORY_COLUMNS:], torch.tensor([0.02, -0.01, 0.03, 0.3, 4.0]))
    shifted_past, shifted_state = past.clone(), state.clone()
    shifted_past[0, :2] += 0.1
    shifted_state[0, :2] += 0.1
    moved_tokens = tokens.clone()
    moved_tokens[..., 3:5] += 0.1
    torch.testing.assert_close(PolicyProcessor.relation_features(moved_tokens, shifted_state, shifted_past), moving,
                               atol=1e-6, rtol=0)


def test_a_turned_scene_is_the_token_builders_scene_turned_about_the_object_in_scene_and_base_frames():
    rotation_base_scene = Rotation.from_euler("z", 0.7).as_matrix()
    base_from_scene = make_pose(rotation_base_scene, [0.1, 0.2, 0.0])
    hand = make_pose(TOP_DOWN, [0.45, 0.02, 0.2])
    object_pose = make_pose(Rotation.from_euler("z", 0.4).as_matrix(), [0.5, -0.1, 0.0])
    target = make_pose(Rotation.from_euler("z", -0.3).as_matrix(), [0.3, 0.2, 0.0])
    goals = [make_pose(Rotation.from_euler("z", 0.1 * k).as_matrix() @ TOP_DOWN, [0.48, -0.05 + 0.02 * k, 0.1])
             for k in range(4)]
    angle = 2.0
    about_object = object_pose @ make_pose(Rotation.from_euler("z", angle).as_matrix(), [0, 0, 0]) \
        @ np.linalg.inv(object_pose)

    def observed(hand_pose, entities, goal_poses):
        tokens = build_tokens(hand_pose, 0.6, 1.5, [("object", entities[0]), ("target", entities[1])])
        in_base = [base_from_scene @ pose for pose in [hand_pose, *goal_poses]]
        rows = np.array([[*pose[:3, 3], *to_r6d(pose[:3, :3]), 0.6, 1.5] for pose in in_base], np.float32)
        return tokens[None], rows[:1], rows[None, 1:]

    tokens, state, action = observed(hand, [object_pose, target], goals)
    expected = observed(about_object @ hand, [about_object @ object_pose, about_object @ target],
                        [about_object @ goal for goal in goals])
    earlier_hand = make_pose(TOP_DOWN, [0.40, 0.05, 0.23])
    _, past_state, _ = observed(earlier_hand, [object_pose, target], goals)
    _, expected_past, _ = observed(about_object @ earlier_hand, [object_pose, target], goals)
    *turned, turned_past = turn_about_object(tokens, state, action, rotation_base_scene, np.array([angle]),
                                             past_state)
    for got, want in zip(turned, expected):
        assert got.dtype == want.dtype
        np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(turned_past, expected_past, atol=1e-5)   # the same axis as the current state
    unturned = turn_about_object(tokens, state, action, rotation_base_scene, np.zeros(1), past_state)
    for got, want in zip(unturned, (tokens, state, action, past_state)):
        np.testing.assert_allclose(got, want, atol=1e-6)
